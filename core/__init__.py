"""VolFMaps core: volumetric functional maps on plain NumPy/SciPy arrays (no Blender).

Public API (stable names other tools rely on):

- meshes: :class:`TriMesh`, :class:`TetMesh`, :func:`read_mesh`, :func:`write_mesh`
- tetrahedralisation: :func:`tetrahedralize` -> ``(TetMesh, SurfaceEmbedding)``
- operators: :func:`laplacian` -> ``(stiffness, mass)``
- bases: :func:`eigen_basis`, :func:`cmh_basis`, :func:`orthoprods_basis` -> :class:`Basis`
- placed volumes: :func:`untangle` (no inverted tet), :func:`transfer_points` (points through the volume)
- retopology: :func:`wrap` (the source's mesh laid on the target surface and relaxed)
- matching: :func:`match` with :class:`MatchOptions` -> :class:`MatchResult`; :class:`DiskCache`
  keeps tet meshes and bases between runs (fTetWild is not deterministic)
- metrics: :mod:`core.metrics` (geodesic_error, coverage, continuity, dirichlet_energy, flipped_tets)
- errors: every error meant for the user is a :class:`VolFMapsError`
"""

from . import metrics
from .basis import Basis, cmh_basis, eigen_basis, lbo_basis, orthoprods_basis
from .cache import DiskCache
from .confidence import MapConfidence, map_confidence
from .eigen import EigenResult, eigensolve
from .errors import (
    Cancelled,
    ChildProcessFailed,
    MeshError,
    MeshFormatError,
    SolverError,
    TetrahedralizationError,
    VolFMapsError,
)
from .fmap import FmapEnergyWeights
from .io import read_mesh, read_surface, read_volume, write_mesh
from .mesh import Boundary, TetMesh, TriMesh
from .operators import laplacian
from .pipeline import MatchOptions, MatchResult, match
from .placement import transfer_points
from .precise import SurfacePoints
from .rigging import transfer_weights
from .tetrahedralize import PRESETS, SurfaceEmbedding, embed_surface, tet_quality, tetrahedralize
from .untangling import untangle
from .wrapping import MEND_STEPS, mend_defects, wrap, wrap_defects

__version__ = "0.1.0"

__all__ = [
    "Basis",
    "Boundary",
    "Cancelled",
    "ChildProcessFailed",
    "DiskCache",
    "EigenResult",
    "FmapEnergyWeights",
    "MapConfidence",
    "MatchOptions",
    "MatchResult",
    "MeshError",
    "MeshFormatError",
    "PRESETS",
    "SolverError",
    "SurfaceEmbedding",
    "SurfacePoints",
    "TetMesh",
    "TetrahedralizationError",
    "TriMesh",
    "VolFMapsError",
    "cmh_basis",
    "eigen_basis",
    "eigensolve",
    "embed_surface",
    "laplacian",
    "lbo_basis",
    "map_confidence",
    "match",
    "metrics",
    "orthoprods_basis",
    "read_mesh",
    "read_surface",
    "read_volume",
    "tet_quality",
    "tetrahedralize",
    "transfer_points",
    "transfer_weights",
    "untangle",
    "wrap",
    "wrap_defects",
    "mend_defects",
    "MEND_STEPS",
    "write_mesh",
]
