"""The end-to-end matching pipeline: ``core.match(source, target, options)``.

Surfaces are tetrahedralised, volume bases computed, a functional map estimated (descriptors +
energy, known identity, or landmarks), refined by ZoomOut, and converted into point maps on the
ORIGINAL input surfaces (Alg. 3 through the surface embedding) and on the volumes; the source's
tet mesh is placed in the target (Alg. 1). ``options.space = "surface"`` runs the same pipeline on
the surface LBO instead, for comparison.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import threading
import time
from dataclasses import dataclass, field, fields, replace

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from .basis import Basis, cmh_from_lbo, eigen_basis, orthoprods_from_lbo
from .descriptors import default_descriptors, wkm
from .eigen import blas_controller, blas_threads
from .errors import VolFMapsError
from .fmap import (
    FmapEnergyWeights,
    constant_column,
    fast_zoomout,
    fmap_energy_terms,
    icp_refine,
    optimize_fmap,
    zoomout,
)
from .gradients import orientation_operators
from .jsonable import jsonable
from .mesh import TetMesh, TriMesh, mean_edge_length
from .metrics import MIRRORED_SHARE, _enclosed_volume, cycle_distance, normalization, orientation_reversal
from .operators import surface_mass
from .placement import (
    _project_boundary_where_valid,
    boundary_positions,
    harmonic_interior,
    place_volume,
    project_onto_surface,
    volume_map_from_placement,
)
from .pointmap import farthest_point_sampling, fmap_to_pointmap, pointmap_to_fmap, sample_cell_masses
from .precise import SurfacePoints, vertex_to_point_map
from .progress import CancelFlag, ProgressCallback, Reporter, _is_cancelled
from .registration import deformation_residuals, normalised, register_smooth
from .spectral_metrics import fmap_laplacian_commutativity, fmap_orthogonality
from .symmetry import rigid_symmetries
from .tetrahedralize import (
    PRESETS,
    SurfaceEmbedding,
    check_edge_length_fac,
    embed_surface,
    tetrahedralize,
)
from .transfer import connectivity_transfer, coordinate_extrapolation, weighted_lstsq

__all__ = ["MatchOptions", "MatchResult", "match", "mesh_digest", "surface_domain", "tetrahedralize_key"]


@dataclass(frozen=True)
class MatchOptions:
    """Options of :func:`match`. The defaults are the product's measured best (``docs/matching.md``);
    :meth:`paper` gives the supplementary's Sec. H settings exactly.

    By default the correspondence is computed on the surfaces (the more accurate evidence on every shared
    pair with ground truth), automatic maps refine initial maps of several sizes with the orientation term
    (:attr:`multi_start`), keep the most self-consistent one and are matched again when it looks mirrored,
    shapes sharing one mesh get one-to-one rounds, and the source's tet mesh is placed in the target from that
    surface correspondence with no inverted tet (:mod:`core.placement`).

    Attributes
    ----------
    correspondence : {"auto", "identity", "landmarks"}
        How the initial map is found: descriptors only; the same vertex numbering on both shapes;
        or descriptors plus wave-kernel maps at ``landmarks``.
    landmarks : (m, 2) int array-like or None
        Pairs (source surface vertex, target surface vertex) for ``"landmarks"``.
    basis : {"lbo", "cmh", "orthoprods"}
        Basis ZoomOut works in. CMH replaces the last 3 functions by the coordinates;
        Orthoprods uses ``orthoprods_k`` eigenfunctions and their products.
    space : {"surface", "volume"}
        Where the correspondence is computed: on the surface LBO (default) or with volumetric functional
        maps (the paper). The volume is placed in the target either way when ``transfer_volume``.
    n_eigen : int
        Eigenpairs computed per shape (descriptors are built on them): 200.
    k_init : int or None
        Size of the initial map. None (default): for automatic maps with ``multi_start``, each size in
        :data:`MULTI_START_SIZES` is tried (40 without it); 20 with landmarks or identity (measured best on
        FAUST); the paper uses 20.
    k_final : int
        Size after ZoomOut: 120.
    zoomout_step : int
        5.
    zoomout : {"full", "fast", "none"}
    fast_samples : int
        Farthest-point samples of the target for fast ZoomOut (5000), weighted by their
        Voronoi-cell masses; the source is searched at full resolution.
    n_descriptors : int
        WKS energies (100); every ``descriptor_subsample``-th (10) enters the energy.
    descriptor_subsample : int
    weights : FmapEnergyWeights
        Energy weights (reference: 0.1 / 1 / 1e-3).
    orientation_weight : float or None
        Weight of the orientation-preserving term (0, the paper's energy, disables it; None, the
        default: :data:`AUTOMATIC_ORIENTATION_WEIGHT`, 0.03, for automatic maps, 0 otherwise). Its
        operators are scaled to the descriptor-commutativity ones, so one weight fits surfaces and
        volumes. Automatic maps without it were worse on every shared pair (TOSCA dog 0.147 against
        0.024); 0.03 beat 0.01 on hard non-isometric pairs and coarse tet meshes (``docs/matching.md``).
        With landmarks it does not help.
    icp_iterations : int
        ICP refinement steps of the initial map (0: none).
    landmark_weight : float
        With landmarks: weight of their wave-kernel maps in every point-map search of the refinement, so
        they constrain the whole of ZoomOut and not only the initial map (default 1, same units as the
        basis; 0, as in the paper, uses them as descriptors only). FAUST with 5 landmarks: 0.0169 m ->
        0.0164 m.
    preset : str
        fTetWild preset for surfaces (see :data:`core.PRESETS`).
    edge_length_fac : float or None
        Overrides the preset's target tet edge length, relative to the bounding-box diagonal
        (balanced: 0.03). None keeps the preset's. Finer tets cost time and helped FAUST only a
        little (``docs/matching.md``).
    mass : {"lumped", "consistent"}
    orthoprods_k : int
        Eigenfunctions Orthoprods multiplies (40).
    multi_start : bool
        Automatic matching with an automatic ``k_init``: refine initial maps of every size in
        :data:`MULTI_START_SIZES` (10, 15, 20, 30), and the spatial one (:attr:`spatial_start`), and keep the most
        self-consistent map: the smallest
        product of its Laplacian commutativity and its cycle distance (:func:`core.metrics.cycle_distance`)
        (default True; False in :meth:`paper`). On FAUST, FAUST_r, TOSCA dog, TOSCA horse and cat -> lion this
        picks the most accurate candidate or one within 0.0003 of it (measured with the orientation term 0.01;
        cat -> lion: 0.197 with 20 and 40 only -> 0.0505; ``docs/matching.md``). The candidates are ranked after a
        ZoomOut on :data:`DRAFT_SAMPLES` target samples, and the kept draft's map takes one more ZoomOut step on all
        vertices: on the 17 pairs measured the same candidate or one within 0.0007 of it, FAUST 3 s faster; the step
        instead of a full ZoomOut from the kept initial map: 2 searches of all vertices instead of 22, the shared
        pairs within 2% (FAUST 0.0063 -> 0.0059, the TOSCA horse 0.0167 -> 0.0170).
    spatial_start : bool
        With ``multi_start``: one more candidate, a :data:`SPATIAL_START_SIZE` x :data:`SPATIAL_START_SIZE` map
        from where the shapes lie (``initial_map="spatial"``), ranked with the others by the same rule (default
        True; about 2.5 s more at FAUST size). Intrinsic descriptors cannot tell a shape from its symmetric
        copies: a bar twisted and bent, matched automatically, came out end to end (1.43 x cbrt(volume)); the
        spatial candidate gives 0.20, and the rule kept it on Python 3.13 + NumPy 2 but not on 3.11 + NumPy 1,
        where the end-to-end map scored better (a symmetry scores alike). On shapes placed or posed differently
        it scores poorly and is not kept (FAUST: 0.54 m, its Laplacian commutativity 0.41 against 0.19;
        ``docs/matching.md``).
    volume_start : bool
        With ``multi_start`` on two tet meshes matched on their surfaces: one more candidate per size in
        :data:`VOLUME_START_SIZES` (20), started from the volume's map (``initial_map="volume"``) and ranked with
        the others by the same rule (default True). A twist or a bend changes the volume's spectrum less than the
        surface's: on 18 bars twisted and bent (same tets), the default went from 9 above 0.05 x cbrt(volume) to
        4 (all on one bar whose mesh keeps the section's quarter turns as symmetries), ``core.demo``'s bar from
        0.18 to exact. It was not kept on FAUST tets, the cactus or armadillo03: up to 7 s more on the small pairs, 54 s
        of 272 on armadillo03's 27,211 tet vertices (``docs/matching.md``).
    symmetric_starts : bool
        With ``multi_start``, when the source surface has rigid symmetries (proper rotations carrying its vertices
        onto its vertices, :func:`core.symmetry.rigid_symmetries`: a square bar's quarter turns, a box's half
        turns): each candidate's twin under the symmetry that lies nearest to where the shapes lie (the spatial
        map, :func:`spatial_nearest`), refined from :data:`SYMMETRIC_START_SIZE` and ranked with the others
        (default True). Intrinsic evidence cannot tell symmetric copies apart; where they are, the shapes'
        positions pick one. On 18 procedural bars twisted and bent the maps above 0.05 x cbrt(volume) fell from
        4 to 2 (all on the 16 x 4 x 4 bar) and none got worse by more than 0.011. Shapes without such a
        symmetry (bodies, animals, fTetWild's meshes; a mirror image is not a rotation) get no twin and pay only
        the search (``docs/matching.md``).
    registered_start : bool
        With ``multi_start`` or landmarks, on surfaces (``space="surface"``): one more candidate from where the shapes
        lie, the source deformed smoothly onto the target (``initial_map="registered"``,
        :func:`core.registration.register_smooth`), ranked with the others by the same rule; where the deformed source
        reproduces the target vertex for vertex (:data:`REGISTRATION_EXACT_RESIDUAL`), the candidate whose map a
        smooth deformation of the source explains best is kept instead
        (:func:`core.registration.deformation_residual`), and elsewhere it is kept only if no other candidate's map is
        explained better (default True; 2-7 s more at FAUST size). A smooth stretch is not the most isometric map, so
        the intrinsic candidates miss it: on the cactus stretched by +-20-35% the volume map went from 0.063-0.092 x
        cbrt(volume) to 0.031-0.033, on two bent square bars from 0.117 and 0.171 to 0.013 and 0.000, on 12 procedural
        creatures with lengthened or widened parts the summed error from 0.435 to 0.260, and cat -> lion from 0.053 to
        0.040; on shapes posed differently (FAUST, TOSCA) it scores poorly and is not kept, or, on FAUST's tet pair,
        scores best and is turned down by the residual (``docs/matching.md``). With landmarks
        (``correspondence="landmarks"``) the registration is guided by them too and compared with the landmarks' own
        map where the deformed source lies within :data:`LANDMARK_REGISTRATION_RESIDUAL` of the target: 8 landmarks on
        12 procedural creatures went from a summed error of 0.354 to 0.165 and on 15 deformed tet pairs from 11 to 15
        within 0.05 x cbrt(volume); the shared pairs, posed or built differently, keep the landmarks' map (the same
        errors; FAUST with 5 landmarks 14.9-15.7 s -> 16.0-18.4 s).
    initial_map : {"descriptors", "spatial", "volume", "registered"}
        How the initial map is estimated: from the descriptor and commutativity energies (default, the paper's),
        or, ``"spatial"``, from the nearest neighbours in space of the two shapes centred and scaled to the same
        RMS radius (no rotation: the shapes are taken as placed alike, as in a scene), or, ``"volume"`` (with
        ``space="surface"``), from the volumetric map (descriptors, energies and ZoomOut on the volume LBO; the
        paper's Alg. 3 reads it on the boundary), started at ``k_init`` and fitted in the surface basis at
        ``k_final`` (no ZoomOut on the surface after it). Surfaces are tetrahedralised for it; with
        ``space="volume"`` it is the descriptor start. ``"registered"`` (with ``space="surface"``): the maps of
        the source deformed smoothly onto the target where they lie (:func:`core.registration.register_smooth`),
        fitted at ``k_final``, with no ZoomOut after them (it would pull a stretched map back to the most
        isometric one).
    transfer_volume : bool
        Also place the source tet mesh in the target.
    defer_target_volume : bool
        Two surfaces with ``transfer_volume``: tetrahedralise only the source beside the correspondence, and the
        target when :attr:`MatchResult.volume_map` or :attr:`MatchResult.target_tets` is first read (default
        True). The placement needs only the source's tets and the target's surface, and fTetWild on the target
        (about 5.5 CPU-s at FAUST size) took the cores the correspondence needed: the default FAUST match
        27% faster (``docs/matching.md``, session 38). False meshes the target beside the correspondence too,
        so the volume map is ready on return.
    placement : {"auto", "boundary", "alg1"}
        How the volume is placed. ``"boundary"``: the source tets' boundary laid on the target surface
        through the surface map, harmonic interior, then untangled (:func:`core.placement.place_volume`).
        ``"alg1"``: the paper's Alg. 1 (``Phi_M C Phi_N^+ x_N``). ``"auto"`` (default): the exact Alg. 1
        for identity on tet meshes, ``"boundary"`` otherwise.
    untangle : bool
        Remove every inverted tet of the placed volume (:func:`core.untangling.untangle`; default True).
        ``diagnostics`` report the inverted tets before and after.
    working_vertices : int or None
        Surfaces with more vertices are matched on proxies decimated to about this many (quadric error,
        :mod:`core.proxy`), tetrahedralised from the proxies, and the point maps lifted back to every input
        vertex in linear time; the tets and bases then cost the same at any input resolution. Default
        8,000 (FAUST's 6,890 are matched as they are); None matches at full resolution, as the paper does.
    retry_mirrored : bool
        With ``correspondence="auto"`` or ``"landmarks"``: when the surface map looks mirrored
        (``diagnostics["surface_orientation_reversed"]`` above :data:`core.metrics.MIRRORED_SHARE`),
        match again with ``k_init`` at least 40 and the orientation term (0.03 unless set) on the
        same tets and bases, and keep the less mirrored result (``diagnostics["mirrored_retry"]``
        says what happened). On by default; the paper has no such step. FAUST 089 -> 090 surface:
        0.055 m -> 0.020 m. Landmarks that all lie on a mirror plane of the shape (a body's midline, a
        bar's diagonal) cannot tell it from its mirror image, and landmark matching has no orientation
        term unless set: on a square bar twisted by 1 rad, three such landmarks gave a map reversed
        everywhere (0.36 x cbrt(volume)), and the retry gives the exact one.
    bijective_iterations : int or None
        After ZoomOut, this many rounds of a one-to-one point map (a linear assignment) and the functional
        map fitted to it (:mod:`core.bijective`; surface correspondence only, up to
        :data:`core.bijective.MAX_ASSIGNMENT_CELLS`); stops early when a round changes under 0.5% of the
        map, and gives up when the map does not settle. None (default): 6 when the two surfaces share one
        mesh (:func:`shared_mesh`: same vertices and faces, a fitted template, where a bijection is the truth),
        else 0; 0 in :meth:`paper`. Tet pairs sharing one mesh also get a one-to-one volume map.
        FAUST 089 -> 090: automatic 0.0136 -> 0.0085 m (from the 10 x 10 start; 0.0203 -> 0.0158 m from the
        40 x 40 one), 5 landmarks 0.0164 -> 0.0085 m, coverage 87% -> 100%, about 1 s per round at
        6,890 vertices (:attr:`candidate_rings`; 4.5-9.5 s dense). Between differently meshed
        shapes a bijection is not the truth and it made maps worse (FAUST_r 0.0125 -> 0.0356, TOSCA dog on
        proxies 0.0245 -> 0.0501; ``docs/matching.md``).
    assignment_candidates : int or None
        Solve each one-to-one round after the first (:data:`core.bijective.DENSE_FIRST_ROUNDS`, dense: it repairs
        what is far off) among about this many candidate partners per vertex, each way
        (:func:`core.bijective.sparse_assignment`, with the previous round's map among them; default
        :data:`core.bijective.ASSIGNMENT_CANDIDATES`, 50). None: dense assignments, every pair a candidate (the
        exact optimum of each round). FAUST 089 -> 090 automatic, six rounds: 0.00825 m in 21 s against the dense
        rounds' 0.00851 m in 29 s; on easy pairs, where a dense round takes under 1 s, a sparse one is slower.
        From :data:`RING_CANDIDATES_MIN_VERTICES` vertices, with :attr:`candidate_rings` set (the default), the
        candidates of every round, the first included, come from mesh rings, and only None (dense) or a number
        matters here.
    candidate_rings : int or None
        Where the candidates of the rounds come from, on surfaces of at least
        :data:`RING_CANDIDATES_MIN_VERTICES` (5,000) vertices. An integer (default 2): each target vertex's candidate
        sources are the source vertices within this many edges of its previous partner and of its nearest
        neighbour in the embedding, and the previous partners of the target vertices within as many edges of it
        (:func:`core.bijective.local_assignment`); the first round's "previous partners" are
        :func:`core.bijective.nearest_permutation` of ZoomOut's map, so no round is dense and no dense costs are
        computed. None: a dense first round, then the spectrally nearest :attr:`assignment_candidates` each way
        (:func:`core.bijective.sparse_assignment`), as on smaller surfaces. FAUST 089 -> 090 automatic: 0.0079 m
        with the rounds in about 6 s, against 0.0077 m in 10.3 s with a dense first round and 18.4 s on spectral
        candidates; 090 -> 089 0.0116 against 0.0121 m; 6,000-vertex creature pairs the same maps, with the rounds
        in 1.5-3.9 s against 9-37 s (``docs/matching.md``).
    full_coverage : bool
        Make the surface map cover the source when the two surfaces do not share one mesh (default False):
        each source vertex is placed on the target by the precise map (:meth:`MatchResult.source_surface_points`),
        and the target's vertices are paired one-to-one with those placed points in spatial blocks of
        :data:`FULL_COVERAGE_BLOCK` (:func:`core.bijective.nearby_assignment`), so nearly every source vertex is
        some target vertex's image. Measured (``docs/matching.md``; share of the source's area hit, error):
        FAUST_r 86.6% -> 96.8% (0.0125 -> 0.0193), TOSCA dog 69.0% -> 98.1% (0.0245 -> 0.0258), horse
        77.1% -> 98.3% (0.0164 -> 0.0177), under 1 s each. It costs accuracy because the snapped truth itself
        covers only about 78% between differently meshed shapes; use it when a transfer from the source must
        leave no gaps. Shapes sharing one mesh get a one-to-one map from ``bijective_iterations`` instead.
        The volume map read off a placed volume is likewise made one-to-one with it (as it is by default for
        tet pairs sharing one mesh).
    child_processes : bool
        Solve the eigenbases (both shapes at once) and the dense one-to-one assignments in child processes of
        the same Python (default True; sparse rounds, :attr:`assignment_candidates`, run here: about 1 s each
        at 6,890 vertices, where a child would add 1 s):
        a crash in the native solvers becomes a :class:`core.ChildProcessFailed` instead of
        ending the process (in Blender, the artist's session), a cancel ends them within 0.1 s (an assignment
        in process runs 4-5 s at 6,890 vertices before a cancel is seen), and the two eigen-solves use both
        cores. False solves them here, one after the other. fTetWild always runs in a child.
    fit_map_size : bool
        When the meshes have fewer vertices than ``k_final`` needs: lower ``k_final`` (and ``k_init``) to what
        they allow and say so in ``diagnostics["map_size_lowered"]`` (the add-on's choice), instead of
        stopping with an error that names the largest size (default False).
    """

    correspondence: str = "auto"
    landmarks: tuple | None = None
    basis: str = "lbo"
    space: str = "surface"
    n_eigen: int = 200
    k_init: int | None = None
    k_final: int = 120
    zoomout_step: int = 5
    zoomout: str = "full"
    fast_samples: int = 5000
    n_descriptors: int = 100
    descriptor_subsample: int = 10
    weights: FmapEnergyWeights = field(default_factory=FmapEnergyWeights)
    orientation_weight: float | None = None
    icp_iterations: int = 0
    preset: str = "balanced"
    edge_length_fac: float | None = None
    mass: str = "lumped"
    orthoprods_k: int = 40
    landmark_weight: float = 1.0
    multi_start: bool = True
    spatial_start: bool = True
    volume_start: bool = True
    symmetric_starts: bool = True
    registered_start: bool = True
    initial_map: str = "descriptors"
    transfer_volume: bool = True
    defer_target_volume: bool = True
    placement: str = "auto"
    untangle: bool = True
    retry_mirrored: bool = True
    working_vertices: int | None = 8000
    bijective_iterations: int | None = None
    assignment_candidates: int | None = 50
    candidate_rings: int | None = 2
    full_coverage: bool = False
    child_processes: bool = True
    fit_map_size: bool = False

    @classmethod
    def paper(cls, **changes) -> MatchOptions:
        """The supplementary's Sec. H settings: volumetric maps, 20 x 20 initial map from 200-eigenfunction
        descriptors, ZoomOut to 120 in steps of 5, no orientation term, no retry, Alg. 1 placement with no
        untangling. Keyword arguments override single fields (e.g. ``correspondence="landmarks"``)."""
        base = cls(space="volume", k_init=20, orientation_weight=0.0, retry_mirrored=False, placement="alg1",
                   untangle=False, landmark_weight=0.0, multi_start=False, registered_start=False,
                   working_vertices=None, bijective_iterations=0)
        if changes.get("space") == "surface":  # the surface comparison of the paper places no volume
            changes = {"transfer_volume": False, **changes}
        return replace(base, **changes)

    def to_dict(self) -> dict:
        """Every option as JSON-ready values (landmarks as a list, weights as a dict)."""
        return {f.name: jsonable(getattr(self, f.name)) for f in fields(self)}

    def validated(self) -> MatchOptions:
        """Check every option's type and range; return a copy with ``landmarks`` as an (m, 2) int array
        and the automatic choices (``k_init``, ``orientation_weight`` of None) resolved."""
        choices = {
            "correspondence": ("auto", "identity", "landmarks"),
            "basis": ("lbo", "cmh", "orthoprods"),
            "space": ("volume", "surface"),
            "zoomout": ("full", "fast", "none"),
            "mass": ("lumped", "consistent"),
            "placement": ("auto", "boundary", "alg1"),
            "initial_map": ("descriptors", "spatial", "volume", "registered"),
        }
        for name, allowed in choices.items():
            if not isinstance(getattr(self, name), str) or getattr(self, name) not in allowed:
                raise VolFMapsError(f"options.{name} must be one of {allowed}, got {getattr(self, name)!r}")
        if not isinstance(self.preset, str) or self.preset not in PRESETS:
            raise VolFMapsError(f"options.preset must be one of {sorted(PRESETS)}, got {self.preset!r}")
        if self.edge_length_fac is not None:
            try:
                check_edge_length_fac(self.edge_length_fac)
            except VolFMapsError as exc:
                raise VolFMapsError(f"options.{exc}") from None
        automatic = self.correspondence == "auto"
        k_init = self.k_init
        if k_init is None:  # automatic: the measured best, within the map sizes asked for
            k_init = 40 if automatic else 20
            if isinstance(self.k_final, int) and isinstance(self.n_eigen, int):
                k_init = max(2, min(k_init, self.k_final, self.n_eigen))
        resolved = {
            "k_init": k_init,
            "orientation_weight": (AUTOMATIC_ORIENTATION_WEIGHT if automatic else 0.0)
            if self.orientation_weight is None else self.orientation_weight,
        }
        for name in ("n_eigen", "k_final", "zoomout_step", "fast_samples", "n_descriptors",
                     "descriptor_subsample", "orthoprods_k", "icp_iterations", "k_init", "bijective_iterations",
                     "assignment_candidates", "candidate_rings"):
            value = resolved.get(name, getattr(self, name))
            if value is None and name in ("bijective_iterations", "assignment_candidates", "candidate_rings"):
                continue
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise VolFMapsError(f"options.{name} must be an integer, got {value!r}")
            if value < (0 if name in ("icp_iterations", "bijective_iterations") else 1):
                raise VolFMapsError(f"options.{name} must be a positive integer, got {value}")
            resolved[name] = int(value)
        wv = self.working_vertices
        if wv is not None and (isinstance(wv, bool) or not isinstance(wv, (int, np.integer)) or wv < 100):
            raise VolFMapsError(f"options.working_vertices must be None or an integer >= 100, got {wv!r}")
        for name in ("transfer_volume", "untangle", "retry_mirrored", "multi_start", "spatial_start",
                     "volume_start", "symmetric_starts", "registered_start", "child_processes", "full_coverage",
                     "fit_map_size", "defer_target_volume"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise VolFMapsError(f"options.{name} must be True or False, got {getattr(self, name)!r}")
        lw = self.landmark_weight
        if isinstance(lw, bool) or not isinstance(lw, (int, float, np.floating, np.integer)) or not np.isfinite(lw) \
                or lw < 0:
            raise VolFMapsError(f"options.landmark_weight must be a finite number >= 0, got {lw!r}")
        weight = resolved["orientation_weight"]
        if isinstance(weight, bool) or not isinstance(weight, (int, float, np.floating, np.integer)) \
                or not np.isfinite(weight) or weight < 0:
            raise VolFMapsError(f"options.orientation_weight must be a finite number >= 0, got {weight!r}")
        resolved["orientation_weight"] = float(weight)
        if not isinstance(self.weights, FmapEnergyWeights):
            raise VolFMapsError("options.weights must be a core.FmapEnergyWeights")
        k_init, k_final, n_eigen = resolved["k_init"], resolved["k_final"], resolved["n_eigen"]
        if k_init < 2 or k_init > k_final:
            raise VolFMapsError(f"need 2 <= k_init <= k_final, got {k_init} and {k_final}")
        if self.basis == "lbo" and k_final > n_eigen:
            raise VolFMapsError(
                f"k_final={k_final} is larger than the basis (n_eigen={n_eigen}): raise n_eigen or lower k_final"
            )
        if k_init > n_eigen:
            raise VolFMapsError(f"k_init={k_init} is larger than n_eigen={n_eigen}")
        lm = None
        if self.correspondence == "landmarks":
            if self.landmarks is None:
                raise VolFMapsError("correspondence='landmarks' needs options.landmarks as (m, 2) pairs")
            lm = np.asarray(self.landmarks)
            if lm.ndim != 2 or lm.shape[1] != 2 or len(lm) == 0:
                raise VolFMapsError(f"options.landmarks must be (m, 2) vertex pairs, got shape {lm.shape}")
            if not np.issubdtype(lm.dtype, np.integer):
                if not np.issubdtype(lm.dtype, np.floating) or not np.isfinite(lm).all() \
                        or not np.array_equal(lm, np.round(lm)):
                    raise VolFMapsError("options.landmarks must be whole vertex ids (no NaN, no fractions)")
                lm = lm.astype(np.int64)
            lm = lm.astype(np.int64)
            if len(np.unique(lm[:, 0])) != len(lm) or len(np.unique(lm[:, 1])) != len(lm):
                raise VolFMapsError("options.landmarks pair a vertex twice: give each landmark vertex once")
        return replace(self, landmarks=lm, **resolved)


class _PendingTargetVolume:
    """The target's tets and the volume map of a match that deferred them (:attr:`MatchOptions.defer_target_volume`):
    made when :attr:`MatchResult.volume_map` or :attr:`MatchResult.target_tets` is first read."""

    def __init__(self, target: TriMesh, options: MatchOptions, cache) -> None:
        self.target, self.options, self.cache = target, options, cache

    def __getstate__(self) -> dict:  # a pickled result keeps what it needs, not the caller's cache
        return {**self.__dict__, "cache": None}

    def complete(self, result: MatchResult) -> None:
        hits: list = []
        start = time.perf_counter()
        tets, _ = _tetrahedralize_shape(self.target, self.options, Reporter(None, None), self.cache, hits,
                                        ftetwild_threads(1))
        seconds = time.perf_counter() - start
        result.target_tets = tets
        d = result.diagnostics
        d["sizes"]["target_tet_vertices"], d["sizes"]["target_tets"] = tets.n_vertices, tets.n_tets
        d["cache_hits"] = hits + d["cache_hits"]
        d["timings"]["target_tetrahedralize_on_demand"] = round(seconds, 4)
        _read_off_volume_map(result, self.options)


@dataclass(eq=False)
class MatchResult:
    """What :func:`match` computed.

    Attributes
    ----------
    surface_map : (n_target_surface,) int ndarray
        For each vertex of the TARGET input surface, the matched vertex of the SOURCE input
        surface (for tet-mesh inputs: of their boundary surfaces).
    source_surface_map : (n_source_surface,) int ndarray
        The other direction: for each source surface vertex, a target surface vertex.
    volume_map : (n_target_tet,) int ndarray or None
        The same for tet vertices: for each target tet vertex a source tet vertex (None for surface
        correspondences without ``transfer_volume``; for two surfaces read off the placed volume, and with
        :attr:`MatchOptions.defer_target_volume` computed when first read, which tetrahedralises the target then).
    C : (k_final, k_final) float ndarray
        Functional map from source to target functions (``C_12`` convention).
    C_init : (k_init, k_init) float ndarray
    source_tets, target_tets : TetMesh or None
        ``target_tets`` likewise made when first read under :attr:`MatchOptions.defer_target_volume`.
    source_surface, target_surface : TriMesh
    source_basis, target_basis : Basis
        The bases ZoomOut worked in. The target's is taken at the source's size (:meth:`core.basis.Basis.scaled`
        by ``diagnostics["target_size_factor"]``: its eigenvalues as if the target had the source's area or
        volume), so that the spectral terms compare the shapes whatever their units; ``C`` maps between these.
    source_embedding, target_embedding : SurfaceEmbedding or None
        Where the input surface's vertices lie on the domain the basis lives on: the tets'
        boundary, or (surface pipeline) the welded, cleaned surface of :func:`surface_domain`.
        None when the basis lives on the input surface itself.
    transferred_volume : TetMesh or None
        The source tet mesh with vertices placed in the target (Alg. 1).
    extrapolated_volume : TetMesh or None
        The source tet mesh fitted to the target boundary and extended inside (Alg. 2).
    diagnostics : dict
        Timings per stage (s; ``timings["all_candidates"]``: every initial map tried and its ZoomOut, the
        other stages are the kept candidate's and the steps after it), sizes, ||C||_O, ||C||_L, flipped
        tets and volume ratios, and ``surface_orientation_reversed``: the share of the target surface the
        surface map mirrors (:func:`core.metrics.orientation_reversal`; above about 0.25 the map is partly
        flipped left/right: add landmarks, or use ``k_init=40``). With several initial maps,
        ``initial_map_selection`` scores each (with its ``deformation_residual`` where the registration was checked)
        and ``initial_map_kept`` names the one kept (``"mirrored retry"`` when the retry replaced it).
    lbo_bases : (Basis, Basis) or None
        The Laplace-Beltrami bases of the two domains (the same objects as ``source_basis`` and
        ``target_basis`` for ``basis="lbo"``).

    The precise (vertex-to-point) maps, computed on first use and kept: :meth:`surface_points` (each target
    surface vertex to a point of the source surface) and :meth:`source_surface_points` (the other way).
    """

    surface_map: np.ndarray
    source_surface_map: np.ndarray
    volume_map: np.ndarray | None = field(repr=False)  # repr must not tetrahedralise a deferred target
    C: np.ndarray
    C_init: np.ndarray
    source_tets: TetMesh | None
    target_tets: TetMesh | None = field(repr=False)
    source_surface: TriMesh
    target_surface: TriMesh
    source_basis: Basis
    target_basis: Basis
    source_embedding: SurfaceEmbedding | None
    target_embedding: SurfaceEmbedding | None
    transferred_volume: TetMesh | None
    extrapolated_volume: TetMesh | None
    diagnostics: dict
    lbo_bases: tuple | None = None
    _precise: dict = field(default_factory=dict, repr=False)
    _pending_target_volume: _PendingTargetVolume | None = field(default=None, repr=False)

    def _surface_functions(self) -> tuple[np.ndarray, np.ndarray]:
        k2, k1 = self.C.shape
        phi = [b.functions[:, :k] for b, k in ((self.source_basis, k1), (self.target_basis, k2))]
        return tuple(p if e is None else e.interpolate(p)
                     for p, e in zip(phi, (self.source_embedding, self.target_embedding)))

    def surface_points(self) -> SurfacePoints:
        """For each target surface vertex, its point on the source surface (a face and barycentric weights).

        The continuous counterpart of :attr:`surface_map` (:func:`core.precise.vertex_to_point_map`): pull a
        source function back with ``points.interpolate(result.source_surface, values)``.
        """
        if "target" not in self._precise:
            phi1, phi2 = self._surface_functions()
            self._precise["target"] = vertex_to_point_map(self.C, phi1, phi2, self.source_surface,
                                                          self.surface_map)
        return self._precise["target"]

    def source_surface_points(self) -> SurfacePoints:
        """For each source surface vertex, its point on the target surface: the continuous counterpart of
        :attr:`source_surface_map` (what :func:`core.wrap` lays the source's mesh on)."""
        if "source" not in self._precise:
            phi1, phi2 = self._surface_functions()
            self._precise["source"] = vertex_to_point_map(self.C.T, phi2, phi1, self.target_surface,
                                                          self.source_surface_map)
        return self._precise["source"]


def _deferred(name: str, doc: str) -> property:
    """A :class:`MatchResult` attribute that a deferred target volume (:class:`_PendingTargetVolume`) fills on
    first read."""
    slot = f"_{name}"

    def read(self: MatchResult):
        pending = self.__dict__.get("_pending_target_volume")
        if self.__dict__.get(slot) is None and pending is not None:
            pending.complete(self)
            self._pending_target_volume = None
        return self.__dict__.get(slot)

    def write(self: MatchResult, value) -> None:
        self.__dict__[slot] = value

    return property(read, write, doc=doc)


MatchResult.volume_map = _deferred("volume_map", "For each target tet vertex a source tet vertex, or None.")
MatchResult.target_tets = _deferred("target_tets", "The target's tet mesh, or None.")


def main_part(domain: TriMesh) -> np.ndarray:
    """(n_faces,) bool: the faces of ``domain``'s largest connected piece, by area."""
    from scipy.sparse.csgraph import connected_components

    n = domain.n_vertices
    e = domain.edges()
    graph = sp.csr_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    face_label = label[domain.faces[:, 0]]
    area = np.bincount(face_label, weights=domain.face_areas, minlength=label.max() + 1)
    return face_label == int(np.argmax(area))


def surface_domain(surface: TriMesh, main_only: bool = False) -> tuple[TriMesh, SurfaceEmbedding | None]:
    """The surface the surface pipeline computes its basis on, and where the input's vertices lie on it.

    Exact duplicate vertices are welded, degenerate faces dropped and inward-wound faces turned outward;
    a vertex no face uses goes to the nearest kept vertex. Users' meshes are often split at seams or carry
    loose vertices, on which the surface Laplacian is singular; the volume pipeline does not need this, since fTetWild
    rebuilds the surface.

    Parameters
    ----------
    surface : TriMesh
    main_only : bool
        Keep only the largest connected piece (by area): the body of a character that comes with eyes, teeth
        or accessories as loose pieces. The other pieces' vertices go to the nearest vertex of the body.

    Returns
    -------
    domain : TriMesh
        ``surface`` itself when it is already clean.
    embedding : SurfaceEmbedding or None
        None when ``domain is surface``; otherwise each input vertex as one domain vertex (weights
        (1, 0, 0); ``face`` and ``tet`` are -1).
    """
    from scipy.spatial import cKDTree

    welded, to_welded = surface.weld(0.0)
    keep = ~welded.degenerate_faces()
    if not keep.any():
        raise VolFMapsError("every face of the surface is degenerate (zero area): there is nothing to match")
    domain, kept = TriMesh(welded.vertices, welded.faces[keep]).remove_unreferenced()
    if main_only:
        body, body_kept = TriMesh(domain.vertices, domain.faces[main_part(domain)]).remove_unreferenced()
        domain, kept = body, kept[body_kept]
    if _enclosed_volume(domain) < 0:  # wound inwards: the orientation term needs outward normals
        domain = TriMesh(domain.vertices, domain.faces[:, ::-1])
    if domain.n_vertices == surface.n_vertices and np.array_equal(domain.faces, surface.faces):
        return surface, None
    welded_to_domain = np.full(welded.n_vertices, -1, dtype=np.int64)
    welded_to_domain[kept] = np.arange(kept.size)
    index = welded_to_domain[to_welded]
    loose = index < 0
    if loose.any():
        index[loose] = cKDTree(domain.vertices).query(surface.vertices[loose])[1]
    n = surface.n_vertices
    weights = np.zeros((n, 3))
    weights[:, 0] = 1.0
    return domain, SurfaceEmbedding(
        face=np.full(n, -1, dtype=np.int64), tet=np.full(n, -1, dtype=np.int64),
        vertex_ids=np.repeat(index[:, None], 3, axis=1), weights=weights,
        distance=np.linalg.norm(surface.vertices - domain.vertices[index], axis=1),
        n_tet_vertices=domain.n_vertices,
    )


def _landmark_vertices(embedding: SurfaceEmbedding | None, surface_ids: np.ndarray) -> np.ndarray:
    if embedding is None:
        return surface_ids
    w = embedding.weights[surface_ids]
    return embedding.vertex_ids[surface_ids, np.argmax(w, axis=1)]


def _zoom_basis(lbo: Basis, vertices: np.ndarray, options: MatchOptions) -> Basis:
    if options.basis == "lbo":
        return lbo
    if options.basis == "cmh":
        return cmh_from_lbo(lbo, vertices, options.k_final - 3)
    return orthoprods_from_lbo(lbo, options.orthoprods_k, 2)


def mesh_digest(mesh: TriMesh | TetMesh) -> str:
    """A content hash of a mesh's arrays (vertex positions and elements)."""
    h = hashlib.sha1()
    h.update(np.ascontiguousarray(mesh.vertices).tobytes())
    cells = mesh.tets if isinstance(mesh, TetMesh) else mesh.faces
    h.update(np.ascontiguousarray(cells).tobytes())
    h.update(type(mesh).__name__.encode())
    return h.hexdigest()


def tetrahedralize_key(mesh: TriMesh, preset: str, edge_length_fac: float | None = None) -> tuple:
    """The cache key :func:`match` stores a tetrahedralisation under (shared with the add-on)."""
    key = ("tetrahedralize", mesh_digest(mesh), preset)
    return key if edge_length_fac is None else (*key, float(edge_length_fac))


_MISSING = object()


_THREAD_LOCKS: dict = {}  # (id(cache), key) -> the lock of an entry a thread of this process is computing
_THREAD_LOCKS_GUARD = threading.Lock()


@contextlib.contextmanager
def _computing_in_this_process(cache, key: tuple, check=None):
    """Hold the entry's lock while computing it: another thread asking for the same entry of the same cache (the
    volume start beside the background tetrahedralisation) waits for it instead of computing it again."""
    with _THREAD_LOCKS_GUARD:
        lock = _THREAD_LOCKS.setdefault((id(cache), key), threading.Lock())
    while not lock.acquire(timeout=0.2):
        if check is not None:
            check()
    try:
        yield
    finally:
        with _THREAD_LOCKS_GUARD:
            _THREAD_LOCKS.pop((id(cache), key), None)
        lock.release()


def _cached(cache: dict | None, key: tuple, hits: list, compute, check=None):
    """``cache[key]``, or ``compute()`` stored there; ``check()`` (a cancel check) runs while waiting for
    another thread or process computing the same entry."""
    if cache is None:
        return compute()

    def stored():
        try:  # a DiskCache entry that is missing or damaged raises KeyError: recompute it
            value = cache[key]
        except KeyError:
            return _MISSING
        hits.append(key[0])
        return value

    value = stored()
    if value is not _MISSING:
        return value
    # a DiskCache shared with another process: whoever takes the lock computes, the other reads it after
    with _computing_in_this_process(cache, key, check), \
            (cache.computing(key, check=check) if hasattr(cache, "computing") else contextlib.nullcontext()):
        value = stored()
        if value is _MISSING:
            value = compute()
            cache[key] = value
    return value


def match(
    source: TriMesh | TetMesh,
    target: TriMesh | TetMesh,
    options: MatchOptions | None = None,
    progress: ProgressCallback | None = None,
    cancel: CancelFlag = None,
    cache: dict | None = None,
) -> MatchResult:
    """Dense correspondence from ``source`` to ``target`` through volumetric functional maps.

    Parameters
    ----------
    source, target : TriMesh or TetMesh
        Two surfaces (tetrahedralised here) or two tet meshes (used as they are).
    options : MatchOptions, optional
        Paper defaults when omitted.
    progress, cancel
        See :mod:`core.progress`. Cancelling raises :class:`core.Cancelled`; nothing is returned.
    cache : dict or DiskCache, optional
        A dict the caller keeps between calls: tetrahedralisations and eigenbases are stored in it
        under content hashes of the meshes and the options they depend on, and reused when the
        same mesh comes again (``diagnostics["cache_hits"]`` lists what was reused). fTetWild
        gives a slightly different tet mesh on every run, so a kept cache (``core.DiskCache`` on
        disk) is what makes results repeatable across processes.

    Returns
    -------
    MatchResult
    """
    given = options or MatchOptions()
    options = given.validated()
    callers_cache = cache  # a deferred target volume keeps only this one (not the match's own) alive
    # the surface correspondence needs no tets: fTetWild runs meanwhile, in its child processes
    background = options.transfer_volume and options.space == "surface" and isinstance(source, TriMesh) \
        and isinstance(target, TriMesh)
    if background or (options.correspondence != "identity" and (options.retry_mirrored or options.multi_start)):
        # every candidate must see the same tet meshes and bases; the volume start (initial_map="volume") reads
        # the background's tets from it instead of running fTetWild again
        cache = {} if cache is None else cache
    report = Reporter(progress, cancel)
    wall = time.perf_counter()
    if _needs_proxies(source, target, options):
        return _match_on_proxies(source, target, given, options, report, cache, wall)
    if background:
        blas_controller()  # before any thread starts (see there)
    deferred = background and options.defer_target_volume
    volumes = _BackgroundTetrahedralization([source] if deferred else [source, target], options, cancel, cache) \
        if background else None
    try:
        # one BLAS thread while fTetWild runs beside: OpenBLAS's idle threads spin between calls and took the
        # cores the background's children (at a lower priority) were waiting for (docs/matching.md, session 33)
        with blas_threads(1 if volumes is not None else None):
            start = time.perf_counter()
            result, options = _estimate(source, target, options, given.k_init is None, report.sub(0.0, 0.75),
                                        cache, _side_by_side() if volumes is not None else 1)
            result.diagnostics["timings"]["all_candidates"] = round(time.perf_counter() - start, 4)
            _refine_one_to_one(result, options, report.sub(0.75, 0.9))
            _cover_source(result, options, report, 0.9)
        if options.transfer_volume:
            # the placement needs only the source's tets: it runs while the target's may still be meshed
            if volumes is not None:
                report(0.9, "waiting for the tetrahedralisation")
                volumes.collect_into(result, 0)
            start = time.perf_counter()
            result.transferred_volume, result.extrapolated_volume, placed = _place_stage(
                [result.source_tets, result.target_tets], [result.source_surface, result.target_surface],
                result.source_surface_map, result.C, [result.source_basis, result.target_basis],
                list(result.lbo_bases), result.C.shape[0], options, isinstance(source, TetMesh),
                report.sub(0.9, 1.0))
            result.diagnostics.update(placed)
            result.diagnostics["timings"]["transfer_volume"] = round(time.perf_counter() - start, 4)
            if deferred:
                result._pending_target_volume = _PendingTargetVolume(target, options, callers_cache)
            elif volumes is not None:
                report(0.99, "waiting for the target's tetrahedralisation")
                volumes.collect_into(result, 1)
            if not deferred and result.volume_map is None:
                _read_off_volume_map(result, options)
    finally:
        if volumes is not None:
            volumes.stop()
    result.diagnostics["total_seconds"] = round(time.perf_counter() - wall, 3)  # stages may overlap
    result.diagnostics["options"] = options.to_dict()
    report(1.0, "match done")
    return result


def _needs_proxies(source, target, options: MatchOptions) -> bool:
    return (options.working_vertices is not None and isinstance(source, TriMesh) and isinstance(target, TriMesh)
            and max(source.n_vertices, target.n_vertices) > options.working_vertices)


def _match_on_proxies(source: TriMesh, target: TriMesh, given: MatchOptions, options: MatchOptions,
                      report: Reporter, cache, wall: float) -> MatchResult:
    """:func:`match` on working-resolution proxies (:mod:`core.proxy`), its point maps lifted to the inputs."""
    from .proxy import compose, embed_on_tets, lift_vertex_map, make_proxies, proxy_landmarks

    report(0.0, f"decimating to about {options.working_vertices} vertices")
    start = time.perf_counter()
    proxies = make_proxies(source, target, options.working_vertices, options.correspondence == "identity")
    inner = replace(given, working_vertices=None, full_coverage=False)  # covered at full resolution, below
    if options.landmarks is not None:
        inner = replace(inner, landmarks=proxy_landmarks(options.landmarks, proxies))
    decimated = time.perf_counter() - start
    r = match(proxies[0].surface, proxies[1].surface, inner, report.sub(0.05, 0.95), report.cancel, cache)
    report(0.95, "lifting the maps to full resolution")
    start = time.perf_counter()
    r.surface_map = lift_vertex_map(r.surface_map, proxies[1], target, proxies[0], source)
    r.source_surface_map = lift_vertex_map(r.source_surface_map, proxies[0], source, proxies[1], target)
    if options.space == "volume":
        r.source_embedding, r.target_embedding = (embed_on_tets(m, t) for m, t in
                                                  ((source, r.source_tets), (target, r.target_tets)))
    else:
        r.source_embedding = compose(proxies[0].embedding, r.source_embedding)
        r.target_embedding = compose(proxies[1].embedding, r.target_embedding)
    r.source_surface, r.target_surface = source, target
    r._precise.clear()  # the precise maps of the proxies: computed again on the inputs when asked for
    _cover_source(r, options, report, 0.97)
    if r.transferred_volume is not None and options.untangle and r.diagnostics.get("placement") == "boundary":
        placed = r.transferred_volume  # on the target's proxy: moved onto the input wherever no tet inverts
        rest_sign = np.sign(r.source_tets.signed_volumes)
        r.transferred_volume = TetMesh(_project_boundary_where_valid(
            placed.vertices, placed.tets, placed.boundary.vertex_ids, target, rest_sign), placed.tets)
    d = r.diagnostics
    d["sizes"].update(source_surface_vertices=source.n_vertices, target_surface_vertices=target.n_vertices)
    d["surface_orientation_reversed"] = orientation_reversal(r.surface_map, source, target)
    d["map_cycle_distance"] = cycle_distance(r.surface_map, r.source_surface_map, source, target)
    d["proxy"] = {"working_vertices": options.working_vertices, "source_vertices": proxies[0].surface.n_vertices,
                  "target_vertices": proxies[1].surface.n_vertices,
                  "source_distance_max": float(proxies[0].embedding.distance.max()),
                  "target_distance_max": float(proxies[1].embedding.distance.max())}
    d["timings"] = {"decimate": round(decimated, 4), **d["timings"],
                    "lift": round(time.perf_counter() - start, 4)}
    d["total_seconds"] = round(time.perf_counter() - wall, 3)
    d["options"] = options.to_dict()
    report(1.0, "match done")
    return r


def shared_mesh(a: TriMesh | TetMesh, b: TriMesh | TetMesh) -> bool:
    """Whether two meshes share one mesh (same vertex count and the same faces or tets on the same vertex
    numbers): a template fitted to two shapes, where a one-to-one map is the truth. Equal vertex counts alone are
    not enough: FAUST_r's remeshed bodies have 5,000 vertices each, and forcing a bijection there made the map
    worse (0.0125 -> 0.0356). The cells may come in another order and their vertices in another order within a
    cell: orienting a deformed copy whose deformation inverted some tets (:meth:`TetMesh.oriented`) swaps two
    vertices of each of those, which also reorders and rewinds its boundary faces, and it is still the same mesh
    (FAUST 090 -> 089 carried through its volume: 65 of 7,977 tets inverted)."""
    cells = [m.faces if isinstance(m, TriMesh) else m.tets for m in (a, b)]
    if a.n_vertices != b.n_vertices or cells[0].shape != cells[1].shape:
        return False
    canonical = [np.sort(c, axis=1) for c in cells]
    canonical = [c[np.lexsort(c.T[::-1])] for c in canonical]
    return bool(np.array_equal(*canonical))


#: The one-to-one refinement runs when ZoomOut's map already uses this share of the vertices. Measured: FAUST
#: 87%, TOSCA dog 69% and horse 77% (the refinement helps), cat -> lion 33% (it made the map worse, 0.197 ->
#: 0.249, and each assignment took 36 s).
ONE_TO_ONE_MIN_USED = 0.5


def _refine_one_to_one(result: MatchResult, options: MatchOptions, report: Reporter) -> None:
    """Make the surface maps one-to-one and refine the map with them (:mod:`core.bijective`), in place."""
    from .bijective import MAX_ASSIGNMENT_CELLS, bijective_refine, inverse_map, mesh_rings

    surfaces = [result.source_surface, result.target_surface]
    iterations = options.bijective_iterations
    if iterations is None:
        iterations = 6 if shared_mesh(surfaces[0], surfaces[1]) else 0
    skip = None
    if iterations == 0 and options.bijective_iterations is None:
        skip = "different meshes (bijective_iterations=None refines only shapes that share one mesh: same faces)"
    elif iterations == 0:
        skip = "bijective_iterations=0"
    elif options.correspondence == "identity":
        skip = "identity correspondence (already exact)"
    elif options.initial_map == "registered":
        skip = "the registered map is kept as it is (the rounds' spectral costs pull a stretch back to an isometry)"
    elif options.space != "surface":
        skip = "volumetric correspondence (space='volume')"
    elif len(np.unique(result.surface_map)) < ONE_TO_ONE_MIN_USED * min(s.n_vertices for s in surfaces):
        skip = (f"ZoomOut's map uses only {len(np.unique(result.surface_map))} of {surfaces[0].n_vertices} "
                "source vertices: too far from one-to-one to refine (a hard or wrong map)")
    elif surfaces[0].n_vertices * surfaces[1].n_vertices > MAX_ASSIGNMENT_CELLS:
        skip = (f"{surfaces[1].n_vertices} x {surfaces[0].n_vertices} vertices is above "
                f"core.bijective.MAX_ASSIGNMENT_CELLS ({8 * surfaces[0].n_vertices * surfaces[1].n_vertices / 1e9:.1f}"
                " GB of costs); surfaces are matched on smaller proxies when working_vertices is set")
    if skip is not None:
        result.diagnostics["one_to_one"] = {"iterations": 0, "skipped": skip}
        return
    start = time.perf_counter()
    k2, k1 = result.C.shape
    embeddings = [result.source_embedding, result.target_embedding]
    phi = result._surface_functions()
    feats = _landmark_features(list(result.lbo_bases), embeddings, options.landmarks, options.landmark_weight)
    feats = [f if f is None or e is None else e.interpolate(f) for f, e in zip(feats, embeddings)]
    weights = np.asarray(surface_mass(surfaces[1].vertices, surfaces[1].faces).diagonal())
    neighbourhoods = None
    if options.candidate_rings is not None and options.assignment_candidates is not None \
            and surfaces[0].n_vertices == surfaces[1].n_vertices >= RING_CANDIDATES_MIN_VERTICES:
        source_rings = mesh_rings(surfaces[0], options.candidate_rings)
        same_faces = np.array_equal(surfaces[0].faces, surfaces[1].faces)  # one mesh: the same rings
        target_rings = source_rings if same_faces else mesh_rings(surfaces[1], options.candidate_rings)
        neighbourhoods = (source_rings, target_rings)
    C, surface_map, changed = bijective_refine(result.C, phi[0], phi[1], weights, iterations,
                                               feats[0], feats[1], report, tolerance=0.005, unstable=(0.8, 0.5),
                                               child_process=options.child_processes,
                                               candidates=options.assignment_candidates,
                                               neighbourhoods=neighbourhoods)
    seconds = round(time.perf_counter() - start, 4)
    d = result.diagnostics
    d["timings"]["one_to_one"] = seconds
    if surface_map is None:
        d["one_to_one"] = {"iterations": 0, "changed": [round(c, 5) for c in changed], "seconds": seconds,
                           "skipped": "the map did not settle (far from one-to-one): ZoomOut's map kept"}
        return
    result.C = C
    result.surface_map = surface_map
    fallback = fmap_to_pointmap(C.T, phi[1], phi[0], report, feats[1], feats[0])
    result.source_surface_map = inverse_map(surface_map, surfaces[0].n_vertices, fallback)
    d["surface_orientation_reversed"] = orientation_reversal(surface_map, surfaces[0], surfaces[1])
    d["map_cycle_distance"] = cycle_distance(surface_map, result.source_surface_map, surfaces[0], surfaces[1])
    if options.basis == "lbo":
        k = min(k1, k2)
        lbos = result.lbo_bases
        d["fmap_orthogonality"] = fmap_orthogonality(C[:k, :k])
        d["fmap_laplacian_commutativity"] = fmap_laplacian_commutativity(
            C[:k, :k], lbos[0].evals[:k], lbos[1].evals[:k] * d.get("selection_spectrum_factor", 1.0))
    d["one_to_one"] = {"iterations": len(changed), "changed": [round(c, 5) for c in changed], "seconds": seconds,
                       "candidates": _candidates_used(options, neighbourhoods is not None),
                       "dense_first_round": neighbourhoods is None}


def _candidates_used(options: MatchOptions, rings: bool) -> str:
    """How the one-to-one rounds chose their candidates, for the diagnostics (the spectral ones after a dense first
    round; the rings in every round)."""
    if options.assignment_candidates is None:
        return "dense"
    if rings:
        return f"mesh rings ({options.candidate_rings})"
    return f"spectral ({options.assignment_candidates} each way)"


#: Fewest vertices for :attr:`MatchOptions.candidate_rings` to apply; smaller surfaces get a dense first round and
#: then the spectral candidates. There the rounds cost a few seconds either way (3,000 vertices: 4.8 s spectral,
#: 3.7 s rings), and the spectral candidates ended closer to the truth on every small pair measured (four
#: 3,000-vertex creature pairs, the cactus 0.0195 against 0.0227, three FAUST tet pairs' 2,300-vertex boundaries);
#: at FAUST's 6,890 the rings in every round gave a map as good (0.0079 against 0.0077 m one way, 0.0116 against
#: 0.0121 the other) in a third of the time, and the dense first round took 9-37 s on 6,000-vertex creatures
#: (``docs/matching.md``).
RING_CANDIDATES_MIN_VERTICES = 5000


#: Spatial block size of :attr:`MatchOptions.full_coverage`'s assignment. Measured on FAUST_r, TOSCA dog and horse
#: (coverage of the source's area, error): 500 gave 96.1-97.2%, 1,500 96.8-98.3% with the smallest error on
#: TOSCA, 3,000 96.8-99.8% but horse 0.0261 against 0.0177 (``docs/matching.md``).
FULL_COVERAGE_BLOCK = 1500

#: The orientation term's weight for automatic maps (``MatchOptions(orientation_weight=None)``, the default; 0 with
#: landmarks). 0.03 against 0.01 (session 20, the default match otherwise): 12 procedural non-isometric creature
#: pairs summed error 0.661 -> 0.579 (legs 1.8 x: 0.095 -> 0.056; worse on two, legs 1.5 x with body 1.4 x:
#: 0.050 -> 0.062), FAUST 0.0065 -> 0.0061, FAUST_r, TOSCA dog and horse the same within 0.0001, cat -> lion
#: 0.0505 -> 0.0528, three FAUST tet pairs 0.0552 -> 0.0423 x cbrt(volume) (``docs/matching.md``).
AUTOMATIC_ORIENTATION_WEIGHT = 0.03

#: Initial-map sizes ``multi_start`` refines. Each costs one initial map and one ZoomOut (about 3.5 s at FAUST
#: size); the product of the final maps' Laplacian commutativity and cycle distance picks among them. A fifth,
#: 40, was dropped in session 18: on 20 measured pairs (shared surfaces, procedural creatures, FAUST tets) and
#: armadillo03 it was kept six times and was then never better by more than 0.0009 but worse by up to 0.031
#: (legs 2x as long: 0.190 against 0.159); the mirrored retry still matches with 40 (``docs/matching.md``).
MULTI_START_SIZES = (10, 15, 20, 30)


#: Size of the initial map of :attr:`MatchOptions.spatial_start`'s candidate.
SPATIAL_START_SIZE = 20

#: In the selection's score the cycle distance counts from this share of the surfaces' mean edge length (relative to
#: sqrt(area), as the distance is). On one shared mesh a candidate can be exactly one-to-one, cycle distance 0,
#: and every such candidate then scored 0 alike, a symmetric copy as well as the truth: on bars twisted and bent
#: the first of them was kept, end to end (1.47 x cbrt(volume)) or twisted (0.46), against a volume start with a
#: Laplacian commutativity of 0.1173-0.1275 where theirs was 0.1305-0.2353 (``docs/matching.md``). The floor only
#: reaches the near-exact: FAUST's candidates are 0.0041-0.0060, the floor there 0.0012.
CYCLE_DISTANCE_FLOOR = 0.1


def selection_score(result: MatchResult) -> float:
    """The selection rule's score of a candidate (smaller is better): its Laplacian commutativity times its cycle
    distance, the latter at least :data:`CYCLE_DISTANCE_FLOOR` of the surfaces' mean edge length over sqrt(area);
    ``inf`` where either is undefined."""
    d = result.diagnostics
    floor = CYCLE_DISTANCE_FLOOR * sum(mean_edge_length(m) / normalization(m)
                                       for m in (result.source_surface, result.target_surface)) / 2
    score = d["fmap_laplacian_commutativity"] * max(d["map_cycle_distance"], floor)
    return float(np.nan_to_num(score, nan=np.inf))


#: A registered candidate whose deformed source lies this close to the target's vertices (mean distance both ways,
#: in mean target edge lengths) reproduces the target vertex for vertex: same-tet pairs deformed smoothly 0.03-0.21,
#: the shared surface pairs, meshed or posed differently, 0.52-0.81 (``docs/matching.md``).
REGISTRATION_EXACT_RESIDUAL = 0.25
#: With landmarks, the registered candidate (guided by them) is compared only where its deformed source lies this close
#: to the target (``registration_residual``, mean target edge lengths): two meshes of one surface sit 0.26-0.30 apart
#: (12 procedural creatures, lengthened or widened, 2,500 against 3,000 vertices), shapes posed or built differently
#: 0.49-0.69 (FAUST, FAUST_r, TOSCA dog and horse, cat -> lion). There the landmarks' own map stays: compared by the
#: automatic rule, the registration won on the dog and on cat -> lion and was worse (``docs/matching.md``, session 34).
LANDMARK_REGISTRATION_RESIDUAL = 0.4
#: A registered candidate scoring within this factor of the best is compared with it by the deformation residual
#: (:func:`_prefer_registration`): the scores of equally good candidates differ by up to a few percent (FAUST's
#: sizes 10 and 15: 2%), the registered one's by 1.00-1.12 x where it is the truth (creatures widened or with legs
#: shortened) and by 1.31 x and more where it is not (TOSCA dog, FAUST, horse: 1.31-4.6 x; ``docs/matching.md``,
#: session 31).
REGISTRATION_SCORE_TIE = 1.15
#: Size of the initial map each :attr:`MatchOptions.symmetric_starts` twin is refined from.
SYMMETRIC_START_SIZE = 20

#: With several candidates (:attr:`MatchOptions.multi_start`), each is ranked after a ZoomOut on this many
#: farthest-point samples of the target (``zoomout="fast"``), and only the kept one's map is finished on all vertices,
#: by one ZoomOut step at its final size (session 38: as accurate as a full ZoomOut from its initial map on the shared
#: pairs, for 2 searches of all vertices instead of 22); 0 ranks full maps.
DRAFT_SAMPLES = 1500
#: Targets whose ZoomOut runs on at most this many times :data:`DRAFT_SAMPLES` vertices are ranked on full maps: their
#: drafts cost nearly a full ZoomOut (FAUST's tet pair, 2,204 boundary vertices: the same map, 107 s against 104 s).
#: 1.5 until session 38: FAUST's tet pair has 2,200-2,300 boundary vertices as fTetWild draws them, so some draws
#: were drafted and others not; at 1.9 (2,850) none is.
DRAFT_MIN_SHARE = 1.9

#: Sizes of the volume's initial maps behind :attr:`MatchOptions.volume_start`'s candidates; the surface basis
#: takes the volume's map at the same size.
VOLUME_START_SIZES = (20,)


def spatial_nearest(source_points: np.ndarray, target_points: np.ndarray) -> np.ndarray:
    """Each target point's nearest source point once both sets are centred and scaled to unit RMS radius.

    Parameters
    ----------
    source_points : (n1, 3) float ndarray
    target_points : (n2, 3) float ndarray

    Returns
    -------
    (n2,) int64 ndarray
    """
    source, target = (normalised(np.asarray(p, dtype=np.float64))[0] for p in (source_points, target_points))
    return cKDTree(source).query(target)[1].astype(np.int64)


def _cover_source(result: MatchResult, options: MatchOptions, report: Reporter, at: float) -> None:
    """:attr:`MatchOptions.full_coverage`: pair the target's vertices one-to-one with the source's vertices placed
    on the target by the precise map (:func:`core.bijective.nearby_assignment`); ``result.surface_map`` in place.
    ``at``: the progress fraction to report the step at."""
    from .bijective import nearby_assignment

    if not options.full_coverage or options.correspondence == "identity":
        return
    d = result.diagnostics
    n_source = result.source_surface.n_vertices
    if len(result.surface_map) == n_source == len(np.unique(result.surface_map)):
        d["full_coverage"] = {"skipped": "the map is already one-to-one (the one-to-one rounds, or the registration "
                                         "on one mesh)"}
        return
    report.check()
    report(at, "covering the source")
    start = time.perf_counter()
    before = len(np.unique(result.surface_map)) / n_source
    placed = result.source_surface_points().positions(result.target_surface)
    result.surface_map = nearby_assignment(result.target_surface.vertices, placed, FULL_COVERAGE_BLOCK)
    result._precise.pop("target", None)
    d["surface_orientation_reversed"] = orientation_reversal(result.surface_map, result.source_surface,
                                                            result.target_surface)
    d["map_cycle_distance"] = cycle_distance(result.surface_map, result.source_surface_map, result.source_surface,
                                             result.target_surface)
    d["full_coverage"] = {"source_vertices_used_before": round(before, 5),
                          "source_vertices_used": round(len(np.unique(result.surface_map)) / n_source, 5),
                          "seconds": round(time.perf_counter() - start, 4)}
    d["timings"]["full_coverage"] = d["full_coverage"]["seconds"]


def _estimate(source, target, options: MatchOptions, automatic_size: bool, report: Reporter, cache,
              side_by_side: int = 1) -> tuple:
    """The correspondence (no placement yet): one estimate, or for automatic matching the best of several.

    With ``multi_start`` and an automatic ``k_init``, initial maps of each size in :data:`MULTI_START_SIZES` are
    refined and the one with the smallest product of the final map's Laplacian commutativity
    (``fmap_laplacian_commutativity``) and its cycle distance (:func:`core.metrics.cycle_distance`: how far the
    two directions are from inverting each other) is kept, preferring maps that do not look mirrored. Neither
    needs ground truth; on 12 procedural non-isometric pairs the product kept maps closer to the most accurate
    candidate than commutativity alone, and the same or equally accurate ones on the five shared pairs
    (``docs/matching.md``). Where the source has rigid symmetries, each candidate's twin nearest the spatial map
    is ranked too (:attr:`MatchOptions.symmetric_starts`). A map that still looks mirrored, automatic or from
    landmarks, is matched again with ``k_init`` at least 40 and the orientation term (``retry_mirrored``).
    With ``side_by_side`` > 1 the candidates are refined in that many threads at once; each
    candidate is computed as it would be alone, so the result is the same (run it so only under a BLAS limit of
    one thread, where the number of threads cannot change a product's rounding).

    Returns
    -------
    result : MatchResult
    options : MatchOptions
        The options of the kept estimate.
    """
    def once(opts: MatchOptions, message: str = "", start_map: np.ndarray | None = None,
             polish: MatchResult | None = None) -> MatchResult:
        sub = report if not message else Reporter(
            None if report.progress is None else lambda f, m: report(f, f"{message}{m}"), report.cancel)
        return _match_once(source, target, opts, sub, None, cache, start_map, polish)

    automatic = options.correspondence == "auto"
    sizes = [options.k_init]
    if automatic and options.multi_start and automatic_size:
        sizes = sorted({max(2, min(k, options.k_final, options.n_eigen)) for k in MULTI_START_SIZES})
    starts = [replace(options, k_init=k) for k in sizes]
    if len(sizes) > 1 and options.spatial_start and options.initial_map == "descriptors":
        starts.append(replace(options, k_init=max(2, min(SPATIAL_START_SIZE, options.k_final, options.n_eigen)),
                              initial_map="spatial"))
    if (len(sizes) > 1 or options.correspondence == "landmarks") and options.registered_start \
            and options.initial_map == "descriptors" and options.space == "surface":
        starts.append(replace(options, initial_map="registered"))
    if len(sizes) > 1 and options.volume_start and options.initial_map == "descriptors" \
            and options.space == "surface" and isinstance(source, TetMesh):
        starts += [replace(options, k_init=max(2, min(k, options.k_final, options.n_eigen)), initial_map="volume")
                   for k in VOLUME_START_SIZES]
    zoomed = target.boundary.surface if isinstance(target, TetMesh) and options.space == "surface" else target
    draft = bool(DRAFT_SAMPLES) and sum(o.initial_map != "registered" for o in starts) > 1 \
        and options.zoomout == "full" \
        and zoomed.n_vertices > DRAFT_MIN_SHARE * DRAFT_SAMPLES

    def drafted(opts: MatchOptions) -> bool:  # the registration's maps have no ZoomOut to draft
        return draft and opts.initial_map != "registered"

    def ranked(opts: MatchOptions, message: str = "", start_map: np.ndarray | None = None) -> MatchResult:
        if drafted(opts):
            opts = replace(opts, zoomout="fast", fast_samples=DRAFT_SAMPLES)
        return once(opts, message, start_map)

    candidates = list(zip(starts, _side_by_side_results(
        [lambda o=o: ranked(o, f"initial map {_start_name(o)}: ") for o in starts],
        [o.initial_map == "registered" for o in starts], side_by_side)))
    names = [_start_name(o) for o in starts]

    def share(r: MatchResult) -> float:  # a collapsed map (nan: no face keeps a proper image) counts as mirrored
        return float(np.nan_to_num(r.diagnostics["surface_orientation_reversed"], nan=1.0))

    scores = [selection_score(r) for _, r in candidates]
    def rank(i: int) -> tuple:
        return share(candidates[i][1]) > MIRRORED_SHARE, scores[i]

    if len(candidates) > 1 and automatic and options.symmetric_starts:
        twins = _symmetric_twins(candidates, ranked)
        candidates += [(o, r) for o, r, _ in twins]
        names += [name for _, _, name in twins]
        scores += [selection_score(r) for _, r, _ in twins]
    best = _prefer_registration(names, [r for _, r in candidates], rank,
                                lambda i: share(candidates[i][1]) > MIRRORED_SHARE, scores,
                                LANDMARK_REGISTRATION_RESIDUAL if options.correspondence == "landmarks" else np.inf)
    options, first = candidates[best]
    if drafted(options):  # ranked on a draft: its map finished at full resolution
        draft_result = first
        sizes = draft_result.diagnostics["sizes"]
        polished = sizes["k_init"] < sizes["k_final"]  # a map fitted at the final size had no ZoomOut to draft
        if polished:
            first = once(options, f"kept map {names[best]}: ", polish=draft_result)
        first.diagnostics["draft_ranking"] = {"samples": DRAFT_SAMPLES, "polished": polished,
                                              "seconds": draft_result.diagnostics["total_seconds"]}
    if len(candidates) > 1:
        first.diagnostics["initial_map_selection"] = {
            name: {
                "laplacian_commutativity": r.diagnostics["fmap_laplacian_commutativity"],
                "cycle_distance": r.diagnostics["map_cycle_distance"],
                "score": score,
                "orientation_reversed": r.diagnostics["surface_orientation_reversed"],
                **({key: r.diagnostics[key] for key in ("deformation_residual", "registration_residual")
                    if key in r.diagnostics})}
            for name, (o, r), score in zip(names, candidates, scores)}
        first.diagnostics["initial_map_kept"] = names[best]
    if not (options.correspondence != "identity" and options.retry_mirrored):  # estimated maps: auto or landmarks
        return first, options
    first_share = share(first)
    retry_options = replace(options, k_init=min(max(options.k_init, 40), options.k_final, options.n_eigen),
                            orientation_weight=options.orientation_weight or AUTOMATIC_ORIENTATION_WEIGHT,
                            retry_mirrored=False, initial_map="descriptors")
    def key(o: MatchOptions) -> tuple:
        return o.k_init, o.orientation_weight, o.initial_map

    unchanged = key(retry_options) == key(options)
    tried = any(key(o) == key(retry_options) for o, _ in candidates)
    if not first_share > MIRRORED_SHARE or unchanged or tried:
        first.diagnostics["mirrored_retry"] = {"first_reversed": first_share, "retried": False}
        return first, options
    second = once(retry_options, "map looked mirrored, retrying: ")
    second_share = share(second)
    kept, kept_options = (second, retry_options) if second_share < first_share else (first, options)
    if kept is second and "initial_map_selection" in first.diagnostics:
        second.diagnostics["initial_map_selection"] = first.diagnostics["initial_map_selection"]
        second.diagnostics["initial_map_kept"] = "mirrored retry"
    kept.diagnostics["mirrored_retry"] = {
        "first_reversed": first_share, "retried": True, "retry_reversed": second_share,
        "kept": "retry" if kept is second else "first",
        "retry_k_init": retry_options.k_init, "retry_orientation_weight": retry_options.orientation_weight,
    }
    kept.diagnostics["total_seconds"] = round(first.diagnostics["total_seconds"]
                                              + second.diagnostics["total_seconds"], 3)
    return kept, kept_options


def _side_by_side_results(tasks: list, long: list, threads: int) -> list:
    """``[task() for task in tasks]``, in ``threads`` threads when more than one: the first task first (what the
    candidates share, the bases and descriptors, is computed once under the cache's locks; the others wait for it),
    then the ``long`` ones (the registration, about 2 s at FAUST size), then the rest, so the threads end together."""
    if threads <= 1 or len(tasks) <= 1:
        return [task() for task in tasks]
    from concurrent.futures import ThreadPoolExecutor

    order = [0] + [i for i in range(1, len(tasks)) if long[i]] + [i for i in range(1, len(tasks)) if not long[i]]
    with ThreadPoolExecutor(max_workers=threads, thread_name_prefix="volfmaps-candidate") as pool:
        futures = {i: pool.submit(tasks[i]) for i in order}
        return [futures[i].result() for i in range(len(tasks))]


def _prefer_registration(names: list, results: list, rank, mirrored, scores: list | None = None,
                         residual_limit: float = np.inf) -> int:
    """The kept candidate's index: the lowest by ``rank`` (a key over indices), checked against the registered candidate
    (:attr:`MatchOptions.registered_start`) by :func:`core.registration.deformation_residual`, the mean distance left
    after the best smooth deformation of the source (as many eigenfunctions as the maps have) is fitted to a map.
    Mirrored candidates are not compared: a reflection is smooth too.

    - Where the deformed source reproduces the target vertex for vertex (its ``registration_residual`` at most
      :data:`REGISTRATION_EXACT_RESIDUAL`), the candidate with the lowest residual is kept. Where the shapes lie
      alike, the score prefers the most isometric map, not the truth of a stretch or a bend, and the registration
      alone can slide along a surface that lies on itself (a bent box, a twisted square bar); the lowest residual
      was the most accurate candidate on 12 of 12 same-tet pairs (``docs/matching.md``, session 29).
    - Elsewhere the registered candidate is kept only if it ranks first, or scores within
      :data:`REGISTRATION_SCORE_TIE` of the first (``scores``, the candidates' selection scores, given), and no other
      candidate's map is explained better by a smooth deformation: its own map was fitted to do just that, so a
      lower residual elsewhere means the registration settled on a wrong fit. Its cycle distance is small by
      construction (both directions come from one deformation), so the score alone kept such fits: FAUST's tet pair
      of two poses, 4 of 5 fTetWild draws at 0.57-0.67 x cbrt(volume) against 0.05-0.08 (``docs/matching.md``,
      session 30). Within the tie a registered map with the lowest residual is kept even if it does not rank first:
      a body 1.6 x wider, 0.0097 against 0.0225 (session 31).
    - A registration whose ``registration_residual`` is above ``residual_limit`` is not compared at all: landmark
      matching gives :data:`LANDMARK_REGISTRATION_RESIDUAL`, so the registration, guided by the landmarks, wins only
      where the shapes lie alike.
    """
    best = min(range(len(results)), key=rank)
    if "registered" not in names:
        return best
    i = names.index("registered")
    registered = results[i]
    residual = registered.diagnostics.get("registration_residual", np.inf)
    if not residual <= residual_limit:
        return min((j for j in range(len(results)) if j != i), key=rank, default=best)
    exact = residual <= REGISTRATION_EXACT_RESIDUAL
    near_first = best == i or (scores is not None and not mirrored(best)
                               and scores[i] <= REGISTRATION_SCORE_TIE * scores[best])
    if mirrored(i) or not (exact or near_first):
        return best
    lbo = registered.lbo_bases[0]
    functions = lbo.functions[:, :registered.C.shape[1]]
    if registered.source_embedding is not None:
        functions = registered.source_embedding.interpolate(functions)
    compared = [j for j in range(len(results)) if not mirrored(j)]
    residuals = [np.inf] * len(results)
    for j, value in zip(compared, deformation_residuals(registered.source_surface, registered.target_surface,
                                                        [results[j].surface_map for j in compared], functions,
                                                        lbo.evals)):
        residuals[j] = value if np.isfinite(value) else np.inf  # nan from a degenerate basis
    for r, residual in zip(results, residuals):
        r.diagnostics["deformation_residual"] = residual if np.isfinite(residual) else None  # None: not compared
    if exact:
        return int(np.argmin(residuals)) if np.isfinite(min(residuals)) else best
    if residuals[i] <= min(residuals):
        return i
    if best != i:
        return best
    return min((j for j in range(len(results)) if j != i), key=rank, default=best)


def _symmetric_twins(candidates: list, once) -> list:
    """:attr:`MatchOptions.symmetric_starts`: for each candidate, its twin under the source's rigid symmetries
    (:func:`core.symmetry.rigid_symmetries`) that lies nearest to the spatial map, refined from
    :data:`SYMMETRIC_START_SIZE`; none for a candidate that itself lies nearest.

    Returns
    -------
    list of (MatchOptions, MatchResult, str)
        Each twin's options, result and key in ``diagnostics["initial_map_selection"]`` (``"20 volume x symmetry
        3"``: the candidate ``"20 volume"`` composed with the third symmetry found).
    """
    source, target = candidates[0][1].source_surface, candidates[0][1].target_surface
    symmetries = rigid_symmetries(source.vertices, mean_edge_length(source))
    if not symmetries:
        return []
    spatial = source.vertices[spatial_nearest(source.vertices, target.vertices)]
    twins: list = []
    for base, result in candidates:
        maps = [result.surface_map] + [symmetry[result.surface_map] for symmetry in symmetries]
        off = [float(np.linalg.norm(source.vertices[m] - spatial, axis=1).mean()) for m in maps]
        nearest = int(np.argmin(off))
        if nearest == 0:
            continue
        options = replace(base, initial_map="descriptors",
                          k_init=max(2, min(SYMMETRIC_START_SIZE, base.k_final, base.n_eigen)))
        name = f"{_start_name(base)} x symmetry {nearest}"
        twins.append((options, once(options, f"initial map {name}: ", maps[nearest]), name))
    return twins


def _start_name(options: MatchOptions) -> str:
    """A candidate's key in ``diagnostics["initial_map_selection"]``: its size, and how it started unless from
    descriptors (``"20"``, ``"20 spatial"``, ``"10 volume"``)."""
    if options.initial_map == "registered":
        return "registered"
    return str(options.k_init) + ("" if options.initial_map == "descriptors" else f" {options.initial_map}")


def target_size_factor(source: Basis, target: Basis, dimension: int) -> float:
    """The length factor that gives the target's domain the source's total mass (area, or volume for
    ``dimension`` 3): ``(mass_source / mass_target) ** (1 / dimension)``; 1 where a mass is not positive."""
    masses = [float(b.mass.sum()) for b in (source, target)]
    if not all(np.isfinite(m) and m > 0 for m in masses):
        return 1.0
    return (masses[0] / masses[1]) ** (1.0 / dimension)


#: Up to this ratio of lengths, a difference in size between the shapes is read as evidence that they are not
#: isometric (a widened body, lengthened legs: the creature pairs differ by 1.16-1.26 x); beyond it, as other units.
SIZE_EVIDENCE = 1.3


def selection_spectrum_factor(size: float) -> float:
    """What the target's eigenvalues, taken at the source's size, are multiplied by in the selection's Laplacian
    commutativity (:func:`selection_score`): ``size ** 2`` (the target's spectrum at its own size), clamped to
    ``SIZE_EVIDENCE ** +-2``.

    The candidate maps are computed at one size (:meth:`core.basis.Basis.scaled`), which keeps the spectral terms
    comparable whatever the units; but at one size the commutativity prefers the most isometric map, and a
    stretched or widened target is not isometric. At its own size the target's spectrum is off from the
    source's by the change of area, which lifts every candidate's commutativity by about that much and leaves
    the cycle distance to decide: a body 1.6 x wider has its registered candidate (the truth) at 1.08 x the best
    score read so, 1.37 x at one size. With :data:`REGISTRATION_SCORE_TIE`, the 12 creature pairs sum to 0.181
    against 0.262 at one size (``docs/matching.md``, session 31). A target more than ``SIZE_EVIDENCE`` x larger or
    smaller is read as one in other units and counts as that much off.
    """
    return float(np.clip(float(size) ** 2, SIZE_EVIDENCE ** -2.0, SIZE_EVIDENCE ** 2.0))


def _scaled_mesh(mesh: TriMesh | TetMesh, factor: float) -> TriMesh | TetMesh:
    """``mesh`` scaled by ``factor`` about the origin (the same object for a factor of 1)."""
    if factor == 1.0:
        return mesh
    if isinstance(mesh, TetMesh):
        return TetMesh(mesh.vertices * factor, mesh.tets)
    return TriMesh(mesh.vertices * factor, mesh.faces)


def _volume_initial_map(source, target, options: MatchOptions, bases: list, surfaces: list, on_surface,
                        k: int, report: Reporter, cache) -> np.ndarray:
    """:attr:`MatchOptions.initial_map` ``"volume"``: the surface map (Alg. 3) of the volumetric map started at
    ``options.k_init``, fitted in the surface basis at size ``k``.

    Returns
    -------
    (k, k) float ndarray
    """
    volume = _match_once(source, target, replace(options, space="volume", initial_map="descriptors"),
                         report.sub(0.72, 0.75), report.cancel, cache)
    return _fit_surface_map(volume.surface_map, bases, surfaces, on_surface, k)


def _fit_surface_map(surface_map: np.ndarray, bases: list, surfaces: list, on_surface, k: int) -> np.ndarray:
    """The (k, k) functional map that best carries the bases' first ``k`` functions along ``surface_map`` (for each
    target surface vertex a source one), by least squares on the target surface weighted by its vertex areas."""
    weights = surface_mass(surfaces[1].vertices, surfaces[1].faces).diagonal()
    return weighted_lstsq(on_surface(1, bases[1].functions[:, :k]),
                          on_surface(0, bases[0].functions[:, :k])[surface_map], weights)


def _match_once(
    source: TriMesh | TetMesh,
    target: TriMesh | TetMesh,
    options: MatchOptions,
    progress: ProgressCallback | None,
    cancel: CancelFlag,
    cache: dict | None,
    start_map: np.ndarray | None = None,
    polish: MatchResult | None = None,
) -> MatchResult:
    """One estimate of the correspondence, without the placed volume (:func:`_place_stage` adds it); with
    ``start_map`` (for each target surface vertex a source one) the initial map is fitted to it at ``k_init``.
    With ``polish`` (a draft of the same options, :data:`DRAFT_SAMPLES`) its final map takes one full-resolution
    ZoomOut step at its own size instead of a ZoomOut from an initial map; the result keeps the draft's ``C_init``."""
    report = Reporter(progress, cancel)
    hits: list = []
    timings: dict[str, float] = {}
    clock = time.perf_counter()

    def lap(stage: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        timings[stage] = round(now - clock, 4)
        clock = now

    for name, mesh in (("source", source), ("target", target)):
        if not isinstance(mesh, (TriMesh, TetMesh)):
            raise VolFMapsError(f"the {name} must be a TriMesh or a TetMesh, got {type(mesh).__name__}")
    if type(source) is not type(target):
        raise VolFMapsError("give two surfaces or two tet meshes, not one of each")

    # 1. volumes and the surfaces maps are reported on
    loose_parts = False
    tets: list = [None, None]
    embeddings: list = [None, None]
    if isinstance(source, TetMesh):
        tets = [source.oriented(), target.oriented()]
        surfaces = [t.boundary.surface for t in tets]
        if options.space == "volume":
            embeddings = [embed_surface(s, t) for s, t in zip(surfaces, tets)]
    else:
        surfaces = [source, target]
        if options.space == "volume":  # for the surface correspondence, match() tetrahedralises meanwhile
            found = _tetrahedralize_both(surfaces, options, report.sub(0.0, 0.3), cache, hits)
            tets = [t for t, _ in found]
            if options.space == "volume":
                embeddings = [e for _, e in found]
    lap("tetrahedralize")
    if options.space == "volume":
        domains = tets
    else:  # the surface LBO needs a welded surface without junk; the maps stay on the input vertices
        cleaned = [surface_domain(s) for s in surfaces]
        if cleaned[0][0].n_components() != cleaned[1][0].n_components():
            # loose parts (eyes, teeth, accessories): match the main bodies; the pieces follow the nearest body
            cleaned = [surface_domain(s, main_only=True) for s in surfaces]
            loose_parts = True
        domains, embeddings = [d for d, _ in cleaned], [e for _, e in cleaned]
    if domains[0].n_components() != domains[1].n_components():
        raise VolFMapsError(
            f"the shapes have different numbers of connected components ({domains[0].n_components()} "
            f"vs {domains[1].n_components()}); functional maps need matching components: match on the "
            "surfaces (space='surface' matches the largest pieces and carries the rest), remove loose parts, "
            "or pick a preset that closes them"
        )
    identity_on = domains if isinstance(source, TetMesh) or all(e is None for e in embeddings) else surfaces
    if options.correspondence == "identity" and identity_on[0].n_vertices != identity_on[1].n_vertices:
        raise VolFMapsError(
            f"correspondence='identity' needs the same vertex numbering, but the shapes have "
            f"{identity_on[0].n_vertices} and {identity_on[1].n_vertices} vertices"
        )
    landmarks = options.landmarks
    if landmarks is not None:
        for col, s in enumerate(surfaces):
            if landmarks[:, col].min() < 0 or landmarks[:, col].max() >= s.n_vertices:
                raise VolFMapsError(
                    f"landmark column {col} must index the {('source', 'target')[col]} surface "
                    f"(0..{s.n_vertices - 1})"
                )

    # 2. bases
    n_eigen = min(options.n_eigen, min(d.n_vertices for d in domains) - 1)
    lowered = None
    if options.k_final > n_eigen and options.basis == "lbo":
        if not options.fit_map_size or n_eigen < 2:
            raise VolFMapsError(f"the meshes are too small for k_final={options.k_final} (max {n_eigen}): set "
                                f"k_final and n_eigen to at most {n_eigen}")
        lowered = {"k_final": [options.k_final, n_eigen], "vertices": min(d.n_vertices for d in domains)}
        options = replace(options, k_final=n_eigen,
                          k_init=None if options.k_init is None else min(options.k_init, n_eigen))
    lbos = _eigenbases(domains, n_eigen, options, report, cache, hits)
    # the spectral terms compare two shapes of one size: the target's basis as if it had the source's area
    # (volume), so a target in other units (cm against m) matches as one in the same units
    dimension = 3 if isinstance(domains[0], TetMesh) else 2
    size = target_size_factor(lbos[0], lbos[1], dimension)
    lbos = [lbos[0], lbos[1].scaled(size, dimension)]
    spectral_domains = [domains[0], _scaled_mesh(domains[1], size)]
    spectrum_factor = selection_spectrum_factor(size)
    lap("eigenbasis")
    bases = [_zoom_basis(b, d.vertices, options) for b, d in zip(lbos, domains)]
    k_final = min(options.k_final, bases[0].size, bases[1].size)
    lap("basis")

    # functions on the reported surfaces
    def on_surface(i: int, phi: np.ndarray) -> np.ndarray:
        return phi if embeddings[i] is None else embeddings[i].interpolate(phi)

    # 3. initial map
    report(0.72, "initial functional map")
    # a known identity needs no estimate: the exact map at the final size, no ZoomOut from a small one
    # and the volume's map is fitted at the final size: ZoomOut on the surface moved it away (bars: 0.0003 -> 0.05)
    from_volume = options.initial_map == "volume" and options.space == "surface" and start_map is None
    registered = None
    if options.initial_map == "registered" and options.space == "surface" and start_map is None:
        # the registration's own maps are the result: ZoomOut would pull them to the most isometric map
        registered = register_smooth(surfaces[0], surfaces[1], on_surface(0, lbos[0].functions), lbos[0].evals,
                                     landmarks=landmarks, progress=report.sub(0.72, 0.75), cancel=report.cancel)
        start_map = registered.surface_map
    k0 = k_final if options.correspondence == "identity" or from_volume or registered is not None \
        else options.k_init
    if polish is not None:
        C0 = polish.C
        k0 = k_final = C0.shape[0]
    elif start_map is not None:
        C0 = _fit_surface_map(start_map, bases, surfaces, on_surface, k0)
    elif options.correspondence == "identity" and identity_on is domains:
        C0 = pointmap_to_fmap(np.arange(domains[1].n_vertices), bases[0].functions[:, :k0],
                              bases[1].functions[:, :k0], bases[1].mass)
    elif options.correspondence == "identity":  # same surfaces, different tet meshes: fit on them
        weights = surface_mass(surfaces[1].vertices, surfaces[1].faces).diagonal()  # no element checks
        C0 = weighted_lstsq(on_surface(1, bases[1].functions[:, :k0]),
                            on_surface(0, bases[0].functions[:, :k0]), weights)
    elif from_volume:
        C0 = _volume_initial_map(source, target, options, bases, surfaces, on_surface, k0, report, cache)
    elif options.initial_map == "spatial":  # in the ZoomOut basis directly
        C0 = pointmap_to_fmap(spatial_nearest(domains[0].vertices, domains[1].vertices),
                              bases[0].functions[:, :k0], bases[1].functions[:, :k0], bases[1].mass)
    else:
        lm_vol = None
        if landmarks is not None:
            lm_vol = np.column_stack([_landmark_vertices(embeddings[c], landmarks[:, c]) for c in (0, 1)])
        descr = [
            default_descriptors(lbos[c], None if lm_vol is None else lm_vol[:, c], options.n_descriptors,
                                None, options.descriptor_subsample)
            for c in (0, 1)
        ]
        orient = [None, None]
        if options.orientation_weight > 0:
            # the candidates of multi_start share one computation at their largest size (a map's operators are
            # the leading block of a larger one's)
            k_ops = max(k0, *MULTI_START_SIZES) if options.multi_start and options.correspondence == "auto" else k0
            orient = [_orientation_ops(spectral_domains[c], lbos[c], descr[c], k0, k_ops, cache) for c in (0, 1)]
        terms = fmap_energy_terms(lbos[0], lbos[1], descr[0], descr[1], k0, k0, orient[0], orient[1])
        weights = replace(options.weights, orientation=options.orientation_weight)
        C0 = optimize_fmap(terms, constant_column(lbos[0], lbos[1], k0), weights, report=report)
        if options.icp_iterations:
            C0 = icp_refine(C0, lbos[0].functions[:, :k0], lbos[1].functions[:, :k0],
                            options.icp_iterations, report)
        if options.basis != "lbo":  # re-express the initial map in the ZoomOut basis
            p2p = fmap_to_pointmap(C0, lbos[0].functions[:, :k0], lbos[1].functions[:, :k0], report)
            C0 = pointmap_to_fmap(p2p, bases[0].functions[:, :k0], bases[1].functions[:, :k0],
                                  bases[1].mass)
    lap("initial_map")

    # 4. ZoomOut; landmarks constrain every search through their wave-kernel maps
    feats = _landmark_features(lbos, embeddings, landmarks, options.landmark_weight)
    full_map = None  # the map of all vertices ZoomOut computes last: reused as volume_map
    if polish is not None:  # one step at the draft's size: a point map of all vertices and the map fitted to it
        C, full_map = zoomout(C0, bases[0], bases[1], k_final, options.zoomout_step,
                              progress=report.sub(0.75, 0.9), features1=feats[0], features2=feats[1])
    elif options.zoomout == "none" or k_final <= k0:
        C = C0
        k_final = k0
    elif options.zoomout == "full":
        C, full_map = zoomout(C0, bases[0], bases[1], k_final, options.zoomout_step,
                              progress=report.sub(0.75, 0.9), features1=feats[0], features2=feats[1])
    else:
        samples = farthest_point_sampling(domains[1].vertices, options.fast_samples)
        cells = sample_cell_masses(domains[1].vertices, samples, bases[1].mass)
        C, full_map = fast_zoomout(C0, bases[0], bases[1], k_final, None, samples, options.zoomout_step,
                                   progress=report.sub(0.75, 0.9), sample_weights2=cells,
                                   features1=feats[0], features2=feats[1])
    lap("zoomout")

    # 5. point maps (Alg. 3: the surface map searches only the surfaces' values)
    report(0.9, "point maps")
    phi = [b.functions[:, :k_final] for b in bases]
    surface_feats = [None if f is None else on_surface(i, f) for i, f in enumerate(feats)]
    if registered is not None:
        surface_map, source_surface_map = registered.surface_map, registered.source_surface_map
        if shared_mesh(surfaces[0], surfaces[1]):  # one mesh: one-to-one where the deformed source lies
            from .bijective import inverse_map, nearby_assignment

            surface_map = nearby_assignment(surfaces[1].vertices, registered.positions, FULL_COVERAGE_BLOCK)
            source_surface_map = inverse_map(surface_map, surfaces[0].n_vertices, source_surface_map)
    else:
        if full_map is not None and options.space == "surface" and all(e is None for e in embeddings):
            surface_map = full_map  # ZoomOut's last search was this one: the same functions on the same vertices
        else:
            surface_map = fmap_to_pointmap(C, on_surface(0, phi[0]), on_surface(1, phi[1]), report,
                                           *surface_feats)
        # the other direction, for retopology: C_21 ~ C^T for a near-orthogonal map
        source_surface_map = fmap_to_pointmap(C.T, on_surface(1, phi[1]), on_surface(0, phi[0]), report,
                                              *surface_feats[::-1])
    volume_map = None
    if options.space == "volume":
        volume_map = full_map if full_map is not None else fmap_to_pointmap(C, phi[0], phi[1], report, *feats)
    lap("pointmaps")

    diagnostics: dict = {}
    k_lbo = min(k_final, lbos[0].size, lbos[1].size)
    C_lbo = C
    if options.basis != "lbo":  # the map in the LBO basis, from the map between the domains' vertices
        domain_map = volume_map if options.space == "volume" else full_map
        if domain_map is None:
            domain_map = fmap_to_pointmap(C, phi[0], phi[1], report)
        C_lbo = pointmap_to_fmap(domain_map, lbos[0].functions[:, :k_lbo], lbos[1].functions[:, :k_lbo],
                                 lbos[1].mass)
    diagnostics.update(
        timings=timings,
        cache_hits=hits,
        total_seconds=round(sum(timings.values()), 3),
        sizes={
            "source_tet_vertices": None if tets[0] is None else tets[0].n_vertices,
            "target_tet_vertices": None if tets[1] is None else tets[1].n_vertices,
            "source_tets": None if tets[0] is None else tets[0].n_tets,
            "target_tets": None if tets[1] is None else tets[1].n_tets,
            "source_surface_vertices": surfaces[0].n_vertices,
            "target_surface_vertices": surfaces[1].n_vertices,
            "k_init": k0 if polish is None else polish.diagnostics["sizes"]["k_init"],
            "k_final": k_final,
            "n_eigen": n_eigen,
        },
        surface_orientation_reversed=orientation_reversal(surface_map, surfaces[0], surfaces[1]),
        map_cycle_distance=cycle_distance(surface_map, source_surface_map, surfaces[0], surfaces[1]),
        main_parts_only=loose_parts,
        map_size_lowered=lowered,
        fmap_orthogonality=fmap_orthogonality(C_lbo),
        fmap_laplacian_commutativity=fmap_laplacian_commutativity(
            C_lbo, lbos[0].evals[:k_lbo], lbos[1].evals[:k_lbo] * spectrum_factor
        ),
        target_size_factor=size,
        selection_spectrum_factor=spectrum_factor,
        options=options.to_dict(),
    )
    if registered is not None:
        diagnostics["registration_residual"] = registered.residual
    report(1.0, "match done")
    return MatchResult(
        surface_map=surface_map,
        source_surface_map=source_surface_map,
        volume_map=volume_map,
        C=C,
        C_init=C0 if polish is None else polish.C_init,
        source_tets=tets[0],
        target_tets=tets[1],
        source_surface=surfaces[0],
        target_surface=surfaces[1],
        source_basis=bases[0],
        target_basis=bases[1],
        source_embedding=embeddings[0],
        target_embedding=embeddings[1],
        transferred_volume=None,
        extrapolated_volume=None,
        diagnostics=diagnostics,
        lbo_bases=(lbos[0], lbos[1]),
    )


def _place_stage(tets: list, surfaces: list, source_surface_map: np.ndarray, C: np.ndarray, bases: list,
                 lbos: list, k_final: int, options: MatchOptions, tet_inputs: bool, report: Reporter) -> tuple:
    """The source's tets placed in the target (Alg. 1 or from the boundary), untangled. The boundary placement
    reads only the source's tets (``tets[1]`` may still be None); Alg. 1 and the identity need both.

    Returns
    -------
    transferred, extrapolated : TetMesh or None
    diagnostics : dict
    """
    diagnostics: dict = {}
    transferred = extrapolated = None
    placement = options.placement
    same_tets = tet_inputs and options.correspondence == "identity" and np.array_equal(tets[0].tets, tets[1].tets)
    if placement == "auto":
        placement = "alg1" if same_tets and options.space == "volume" else "boundary"
    if placement == "alg1" and options.space != "volume":
        raise VolFMapsError("placement='alg1' needs the volumetric map: use space='volume' or placement='boundary'")
    if placement == "alg1":
        phi = [b.functions[:, :k_final] for b in bases]
        if same_tets:  # the exact map, in the basis that transfers coordinates best (CMH)
            cmh = [cmh_from_lbo(lbos[i], tets[i].vertices, min(k_final, lbos[i].size) - 3) for i in (0, 1)]
            C_nm = pointmap_to_fmap(np.arange(tets[0].n_vertices), cmh[1].functions, cmh[0].functions, cmh[0].mass)
            transferred = connectivity_transfer(tets[0], tets[1], cmh[0], cmh[1], C_nm)
        else:
            p2p_12 = fmap_to_pointmap(C.T, phi[1], phi[0], report)  # each source vertex -> target
            C_nm = pointmap_to_fmap(p2p_12, phi[1], phi[0], bases[0].mass)
            transferred = connectivity_transfer(tets[0], tets[1], bases[0], bases[1], C_nm)
        # Alg. 2: the source boundary fitted to the target boundary positions it maps to
        bnd0, bnd1 = tets[0].boundary.vertex_ids, tets[1].boundary.vertex_ids
        boundary_map = fmap_to_pointmap(C.T, phi[1][bnd1], phi[0][bnd0], report)
        extrapolated = coordinate_extrapolation(tets[0], bases[0], tets[1].vertices[bnd1[boundary_map]])
        diagnostics["extrapolation_flipped_tets"] = int((extrapolated.signed_volumes <= 0).sum())
    transferred, placement_stats = _place_volume(
        tets[0], surfaces, source_surface_map, transferred, options.untangle,
        lbos[0] if options.space == "volume" else None, report.sub(0.92, 0.99))
    ratio = transferred.signed_volumes / tets[0].signed_volumes
    diagnostics.update(placement=placement, flipped_tets=int((ratio <= 0).sum()),
                       flipped_fraction=float((ratio <= 0).mean()), volume_ratio_min=float(ratio.min()),
                       volume_ratio_max=float(ratio.max()), **placement_stats)
    return transferred, extrapolated, diagnostics


def _volume_map_stage(source_tets: TetMesh, target_tets: TetMesh, placed: TetMesh, options: MatchOptions) -> tuple:
    """Each target tet vertex's source tet vertex, read off the placed volume (for surface correspondences, whose
    ZoomOut gives no volume map): the nearest placed vertex, or one-to-one with the placed vertices when the
    refinement makes maps one-to-one.

    Returns
    -------
    volume_map : (n_target_tet,) int ndarray
    how : str or None
        What made it one-to-one, for the diagnostics.
    """
    rounds = options.bijective_iterations
    if options.correspondence != "identity" and (options.full_coverage or
                                                 (rounds is None and shared_mesh(source_tets, target_tets)) or
                                                 (rounds or 0) > 0):
        # one target vertex per placed source vertex, in spatial blocks (armadillo03: coverage 84% -> 99%)
        from .bijective import nearby_assignment

        return (nearby_assignment(target_tets.vertices, placed.vertices),
                "one-to-one with the placed volume (core.bijective.nearby_assignment)")
    return volume_map_from_placement(target_tets, placed), None


def _read_off_volume_map(result: MatchResult, options: MatchOptions) -> None:
    """``result.volume_map`` from its placed volume and target tets (:func:`_volume_map_stage`), with what made it
    one-to-one and its time in the diagnostics."""
    start = time.perf_counter()
    result.volume_map, how = _volume_map_stage(result.source_tets, result.target_tets, result.transferred_volume,
                                               options)
    if how:
        result.diagnostics["volume_map"] = how
    result.diagnostics["timings"]["volume_map"] = round(time.perf_counter() - start, 4)


def _landmark_features(lbos: list, embeddings: list, landmarks: np.ndarray | None, weight: float) -> list:
    """Wave-kernel maps at the landmarks (2 energies each), scaled by ``weight``: corresponding functions
    that every point-map search of the refinement also matches, so landmarks hold throughout. [None, None]
    without landmarks or with weight 0."""
    if landmarks is None or weight <= 0:
        return [None, None]
    ids = [_landmark_vertices(embeddings[c], landmarks[:, c]) for c in (0, 1)]
    return [weight * wkm(lbos[c], ids[c], n_energies=20, subsample=10) for c in (0, 1)]


class _BackgroundTetrahedralization:
    """The source, or both shapes, tetrahedralised in threads (each fTetWild in its own child process, one fTetWild
    thread each on 2 cores either way) while the caller computes the surface correspondence; :meth:`stop` ends the
    children when the caller fails or is cancelled. The children run at a lower CPU priority: the correspondence,
    which the rest waits for, goes first, and fTetWild takes the cores it leaves idle (a dense one-to-one round's
    solver uses one). Each shape's tets are collected on their own, so the placement (source tets only) can start
    while the target's are still being made."""

    def __init__(self, surfaces: list, options: MatchOptions, cancel: CancelFlag, cache) -> None:
        self._stop = threading.Event()
        self._hits: list = [[], []]
        self._value: list = [None, None]
        self._error: list = [None, None]
        self._seconds = [0.0, 0.0]
        threads = ftetwild_threads(2)

        def stopped() -> bool:
            return self._stop.is_set() or _is_cancelled(cancel)

        def run(i: int) -> None:
            start = time.perf_counter()
            try:
                self._value[i] = _tetrahedralize_shape(surfaces[i], options, Reporter(None, stopped), cache,
                                                       self._hits[i], threads, low_priority=True)
            except BaseException as exc:  # handed to the caller's thread by collect_into
                self._error[i] = exc
            self._seconds[i] = time.perf_counter() - start

        self._threads = [threading.Thread(target=run, args=(i,), name=f"volfmaps-tetrahedralize-{i}", daemon=True)
                         for i in range(len(surfaces))]
        for thread in self._threads:
            thread.start()

    def collect_into(self, result: MatchResult, which: int) -> None:
        """Wait for the source's (``which=0``) or the target's (1) tets and put them, their sizes, the time
        since the start (the later of the two once both are in) and cache hits into ``result``."""
        self._threads[which].join()
        if self._error[which] is not None:
            raise self._error[which]
        name = ("source", "target")[which]
        mesh = self._value[which][0]
        setattr(result, f"{name}_tets", mesh)
        sizes = result.diagnostics["sizes"]
        sizes[f"{name}_tet_vertices"], sizes[f"{name}_tets"] = mesh.n_vertices, mesh.n_tets
        timings = result.diagnostics["timings"]
        timings["tetrahedralize"] = round(max(timings.get("tetrahedralize", 0.0), self._seconds[which]), 4)
        timings["tetrahedralize_overlapped"] = True
        result.diagnostics["cache_hits"] = self._hits[which] + result.diagnostics["cache_hits"]

    def stop(self) -> None:
        self._stop.set()
        for thread in self._threads:
            thread.join()


def _eigenbases(domains: list, n_eigen: int, options: MatchOptions, report: Reporter, cache, hits: list) -> list:
    """Both shapes' LBO bases; with ``options.child_processes`` each in a child process, both at once."""
    from concurrent.futures import ThreadPoolExecutor

    def one(i: int) -> Basis:
        d, sub = domains[i], report.sub(0.3 + 0.2 * i, 0.5 + 0.2 * i)
        return _cached(cache, ("eigenbasis", mesh_digest(d), n_eigen, options.mass), hits,
                       lambda: eigen_basis(d, n_eigen, mass=options.mass, child_process=options.child_processes,
                                           progress=sub), report.check)

    if not options.child_processes:
        return [one(0), one(1)]
    with ThreadPoolExecutor(max_workers=2) as pool:
        futures = [pool.submit(one, i) for i in (0, 1)]
        return [f.result() for f in futures]


def _usable_cores() -> int:
    """The cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # macOS, Windows
        return os.cpu_count() or 1


def _side_by_side() -> int:
    """Candidates :func:`match` refines at once beside the background tetrahedralisation: the cores this process
    may use, at most 2 (each candidate then runs on one BLAS thread)."""
    return min(2, _usable_cores())


def ftetwild_threads(concurrent: int) -> int:
    """Threads for each of ``concurrent`` fTetWild children: the cores this process may use, shared out.

    fTetWild's threads are not free: one FAUST body (balanced) took 9.7-11.9 s of CPU with its default threads
    and 7.9-9.7 s with one (``docs/tetrahedralization.md``). Two children with all cores each contend for them,
    and beside :func:`match`'s surface correspondence every CPU second counts: the match is CPU-bound.
    """
    return max(1, _usable_cores() // max(1, int(concurrent)))


def _tetrahedralize_shape(surface: TriMesh, options: MatchOptions, report: Reporter, cache, hits: list, threads: int,
                          low_priority: bool = False) -> tuple:
    """One shape's tet mesh and embedding from fTetWild (in a child process with ``threads`` threads;
    ``low_priority``: below the caller's, :func:`core.tetrahedralize.tetrahedralize`), through the cache."""
    key = tetrahedralize_key(surface, options.preset, options.edge_length_fac)
    return _cached(cache, key, hits, lambda: tetrahedralize(
        surface, options.preset, progress=report, low_priority=low_priority,
        edge_length_fac=options.edge_length_fac, num_threads=threads), report.check)


def _tetrahedralize_both(surfaces: list, options: MatchOptions, report: Reporter, cache, hits: list) -> list:
    """Both shapes' tet meshes, at the same time: each fTetWild runs in a child process of its own with half the
    cores (:func:`ftetwild_threads`)."""
    from concurrent.futures import ThreadPoolExecutor

    threads = ftetwild_threads(2)

    def one(i: int):
        sub = Reporter(None if report.progress is None else lambda f, m: report(0.5 * f + 0.5 * i, m),
                       report.cancel)
        return _tetrahedralize_shape(surfaces[i], options, sub, cache, hits, threads)

    with ThreadPoolExecutor(max_workers=2) as pool:
        futures = [pool.submit(one, i) for i in (0, 1)]
        return [f.result() for f in futures]


def _place_volume(
    source_tets: TetMesh,
    surfaces: list,
    source_surface_map: np.ndarray,
    alg1: TetMesh | None,
    untangle: bool,
    source_lbo: Basis | None,
    report: Reporter,
) -> tuple[TetMesh, dict]:
    """The source tets in the target: boundary on the target surface, no inverted tet (when ``untangle``).

    With ``alg1`` (the paper's placement) its positions are the start and its boundary is projected onto
    the target surface; otherwise the boundary goes through the surface map and the interior is harmonic.
    """
    ids = source_tets.boundary.vertex_ids
    if alg1 is None:
        positions = boundary_positions(source_tets.vertices[ids], surfaces[0], surfaces[1], source_surface_map)
    elif untangle:
        positions = project_onto_surface(alg1.vertices[ids], surfaces[1])
    else:
        return alg1, {}
    stiffness = None if source_lbo is None else source_lbo.stiffness
    if not untangle:
        return TetMesh(harmonic_interior(source_tets, ids, positions, stiffness), source_tets.tets), {}
    placed, stats = place_volume(source_tets, ids, positions, None if alg1 is None else alg1.vertices, stiffness,
                                 surface=surfaces[1], progress=report)
    keys = ("inverted_before", "inverted_after", "freed_boundary", "boundary_shift_mean", "boundary_shift_max",
            "outer_steps", "evaluations", "restarted_from_rest")
    return placed, {"untangle": {k: stats[k] for k in keys if k in stats}}


def _orientation_ops(mesh: TriMesh | TetMesh, lbo: Basis, descr: np.ndarray, k: int, k_computed: int | None = None,
                     cache=None) -> list:
    """The ``(k, k)`` orientation operators of each descriptor, computed at ``k_computed >= k`` and kept in a
    dict ``cache`` (not in a :class:`core.DiskCache`: cheaper to recompute than to read back; not listed in the
    cache hits)."""
    k_computed = min(max(k, k_computed or k), lbo.functions.shape[1])
    key = ("orientation_operators", mesh_digest(mesh), lbo.size, hashlib.sha1(
        np.ascontiguousarray(descr).tobytes()).hexdigest(), k_computed)

    def compute() -> np.ndarray:
        partners = None
        if isinstance(mesh, TetMesh):
            half = max(1, descr.shape[1] // 2)  # pair far-apart descriptors: their gradients are not parallel
            partners = (np.arange(descr.shape[1]) + half) % descr.shape[1]
        return orientation_operators(mesh, lbo.functions[:, :k_computed], descr, partners)

    ops = _cached(cache if isinstance(cache, dict) else None, key, [], compute)
    return list(ops[:, :k, :k])
