"""Scene settings of the add-on: ``bpy.types.Scene.volfmaps``."""

from __future__ import annotations

import json

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, PointerProperty, StringProperty

from ..core import MatchOptions
from ..core.pipeline import AUTOMATIC_ORIENTATION_WEIGHT, MULTI_START_SIZES

#: The initial-map sizes automatic matching tries, as the help texts say them ("10, 15, 20 and 30").
MULTI_START_TEXT = ", ".join(map(str, MULTI_START_SIZES[:-1])) + f" and {MULTI_START_SIZES[-1]}"


def _is_mesh(self, obj) -> bool:
    return obj is not None and obj.type == "MESH"


class VolFMapsSettings(bpy.types.PropertyGroup):
    """Inputs and options of the VolFMaps operators."""

    source: PointerProperty(
        name="Source", type=bpy.types.Object, poll=_is_mesh,
        description="Mesh whose interior, surface and attributes are transferred (default: the "
                    "selected mesh that is not active)",
    )
    target: PointerProperty(
        name="Target", type=bpy.types.Object, poll=_is_mesh,
        description="Mesh that receives the transfer (default: the active mesh)",
    )
    preset: EnumProperty(
        name="Resolution",
        items=[
            ("draft", "Draft", "Coarse tet mesh: fastest (about 4 s for a 7k-vertex body)"),
            ("balanced", "Balanced", "Default tet mesh resolution (about 6 s for a 7k-vertex body)"),
            ("fine", "Best", "Finer tet mesh with a tighter envelope: slower, closer to the surface"),
        ],
        default="balanced",
        description="fTetWild tetrahedralisation preset",
    )
    edge_length: FloatProperty(
        name="Edge length", default=0.0, min=0.0, max=0.5, precision=3, step=0.1,
        description="Target tet edge length as a fraction of the bounding-box diagonal, overriding the "
                    "resolution preset (0: the preset's; balanced is 0.03; at least 0.005). Smaller is "
                    "finer and slower",
    )
    space: EnumProperty(
        name="Match on",
        items=[
            ("surface", "Surface", "Correspondence from the surface Laplacian (default): 2-5x more accurate "
                                   "than the volume on bodies (docs/matching.md); the volume is still placed"),
            ("volume", "Volume", "Volumetric functional maps (the paper's method)"),
        ],
        default="surface",
        description="Which Laplacian the correspondence is computed with",
    )
    basis: EnumProperty(
        name="Basis",
        items=[
            ("lbo", "LBO", "Laplace-Beltrami eigenfunctions (default): FAUST with 5 landmarks 0.0136 / sqrt(area) "
                           "on the surface, against 0.0146 for CMH and 0.017 for Orthoprods"),
            ("cmh", "CMH", "Eigenfunctions plus the coordinate functions: robust to topology noise; the best volume "
                           "basis on FAUST_r (0.020 against LBO's 0.024)"),
            ("orthoprods", "Orthoprods", "40 eigenfunctions and their products (820 functions): needs meshes of "
                                         "over 820 vertices"),
        ],
        default="lbo",
        description="Function basis the correspondence is refined in",
    )
    n_eigen: IntProperty(name="Eigenfunctions", default=200, min=20, max=2000,
                         description="Eigenfunctions computed per shape (descriptors use them all)")
    k_final: IntProperty(name="Map size", default=120, min=5, max=1000,
                         description="Size of the functional map after ZoomOut")
    correspondence: EnumProperty(
        name="Correspondence",
        items=[
            ("auto", "Automatic", "Find the correspondence from shape descriptors only"),
            ("identity", "Same connectivity", "Source and target have the same vertex numbering"),
            ("landmarks", "Landmarks", "Pairs clicked with Place Landmarks, and vertex groups with the same names "
                                      "on both meshes: FAUST with 5 pairs 0.016 -> 0.009 m"),
        ],
        default="auto",
        description="How the initial correspondence is found",
    )
    landmark_prefix: StringProperty(
        name="Group prefix", default="landmark",
        description="Vertex groups whose names start with this (on both meshes) are landmark pairs",
    )
    zoomout: EnumProperty(
        name="Refinement",
        items=[("full", "ZoomOut", "Full-resolution ZoomOut (default)"),
               ("fast", "Fast ZoomOut", "ZoomOut on 5000 samples, one full-resolution step at the end: 6.7x "
                                        "faster at 55k vertices with 2% more error; 1.5x at 7k vertices")],
        default="full",
        description="Spectral refinement of the functional map",
    )
    k_init: IntProperty(name="Initial map", default=0, min=0, max=200,
                        description="Size of the initial functional map. 0: automatic (for automatic matching, "
                                    f"{MULTI_START_TEXT} are tried and the most self-consistent map is "
                                    "kept; 20 with landmarks; the paper uses 20)")
    orientation_weight: FloatProperty(
        name="Orientation term", default=-1.0, min=-1.0, max=10.0, precision=3,
        description="Weight of the term that keeps maps from mirroring left and right. -1: automatic "
                    f"({AUTOMATIC_ORIENTATION_WEIGHT:g} for automatic matching, the measured best; 0 with landmarks)",
    )
    untangle: BoolProperty(
        name="Untangle volume", default=True,
        description="Remove every inverted tet of the placed volume (Garanzha et al. 2021); off: the raw "
                    "placement, which folds 4-36% of the tets on bodies",
    )
    retry_mirrored: BoolProperty(
        name="Retry mirrored maps", default=True,
        description="When a map (automatic or from landmarks) mirrors more than a quarter of the target (a "
                    "left/right flip), match again with a 40 initial map and the orientation term, and keep the "
                    "less mirrored map (not in the paper)",
    )
    working_vertices: IntProperty(
        name="Working resolution", default=8000, min=0, max=200000,
        description="Meshes with more vertices are matched on decimated copies of about this many vertices and "
                    "the map is lifted back to every vertex: FAUST subdivided to 110k vertices matches in about "
                    "2x the time of 6.9k with a similar error (bench/bench_scale.py). 0: full resolution",
    )
    one_to_one: IntProperty(
        name="One-to-one rounds", default=-1, min=-1, max=20,
        description="Rounds that make the map one-to-one (every vertex used once) and refine it. -1: automatic, "
                    "6 when both meshes share one mesh (same vertices and faces), else off. FAUST: "
                    "automatic 0.017 -> 0.008 m, 100% of the source used, about 1 s per round at 7k vertices; "
                    "between differently meshed shapes it made maps worse. 0: off",
    )
    full_coverage: BoolProperty(
        name="Cover the source", default=False,
        description="Between differently meshed shapes, pair the target's vertices one-to-one with the source's "
                    "by position, so nearly every source vertex is used (FAUST_r 87 -> 97%, TOSCA dog 69 -> "
                    "98%) and a transfer from the source leaves no gaps; the map is then less accurate "
                    "(FAUST_r 0.013 -> 0.019). Off: the most accurate map",
    )
    cache_directory: StringProperty(
        name="Keep tet meshes in", default="", subtype="DIR_PATH",
        description="Folder where tetrahedralisations and eigenbases are kept between sessions, so a match "
                    "repeats exactly (fTetWild varies run to run). Empty: this session only",
    )
    output_points: BoolProperty(name="Point cloud", default=True,
                                description="Write the transferred volume as a point cloud")
    output_tets: BoolProperty(name="Tet mesh", default=True,
                              description="Write the transferred volume as a tet-mesh object")
    last_report: StringProperty(name="Report", default="", options={"SKIP_SAVE"},
                                description="JSON summary of the last run")

    def match_options(self, landmarks=None) -> MatchOptions:
        """The core options these settings stand for."""
        return MatchOptions(
            correspondence=self.correspondence,
            landmarks=landmarks,
            basis=self.basis,
            n_eigen=self.n_eigen,
            k_init=None if self.k_init == 0 else min(self.k_init, self.k_final, self.n_eigen),
            orientation_weight=None if self.orientation_weight < 0 else self.orientation_weight,
            untangle=self.untangle,
            k_final=min(self.k_final, self.n_eigen),
            zoomout=self.zoomout,
            space=self.space,
            retry_mirrored=self.retry_mirrored,
            preset=self.preset,
            edge_length_fac=self.edge_length_fac(),
            working_vertices=None if self.working_vertices == 0 else max(self.working_vertices, 100),
            bijective_iterations=None if self.one_to_one < 0 else self.one_to_one,
            full_coverage=self.full_coverage,
            fit_map_size=True,  # small meshes get the largest map they allow (the report says so)
        )

    def edge_length_fac(self) -> float | None:
        """The fTetWild edge-length override (None: the preset's)."""
        return round(self.edge_length, 6) if self.edge_length > 0 else None

    def cache_path(self) -> str:
        """Absolute path of ``cache_directory`` ('' when unset)."""
        return bpy.path.abspath(self.cache_directory) if self.cache_directory.strip() else ""

    def report_dict(self) -> dict:
        """The last run's report, parsed ({} when there is none)."""
        try:
            return json.loads(self.last_report) if self.last_report else {}
        except ValueError:
            return {}


CLASSES = (VolFMapsSettings,)


_register_classes, _unregister_classes = bpy.utils.register_classes_factory(CLASSES)


def register() -> None:
    """Register the property group and attach it to every scene."""
    _register_classes()
    bpy.types.Scene.volfmaps = PointerProperty(type=VolFMapsSettings)


def unregister() -> None:
    """Remove what :func:`register` added."""
    del bpy.types.Scene.volfmaps
    _unregister_classes()
