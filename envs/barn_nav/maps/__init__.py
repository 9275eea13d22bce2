"""BARN tasks: the container and file format, generator, routes, metrics, importers and exporters.

Importing this package loads numpy and scipy only; mesh (trimesh) and plotting (matplotlib)
libraries are imported by the functions that need them.
"""

from barn_nav.maps.taskset import METRIC_NAMES, TaskError, TaskSet, validate_grids
from barn_nav.maps.paths import has_inflated_route, has_route, shortest_paths
from barn_nav.maps.generator import generate_grids, generate_taskset
from barn_nav.maps.metrics import difficulty_metrics
from barn_nav.maps.dataset import default_taskset, resolve_taskset
from barn_nav.maps.importers import import_barn_worlds, import_meshes, import_rosmaps
from barn_nav.maps.exporters import export_task

__all__ = [
    "METRIC_NAMES",
    "TaskError",
    "TaskSet",
    "default_taskset",
    "difficulty_metrics",
    "export_task",
    "generate_grids",
    "generate_taskset",
    "has_inflated_route",
    "has_route",
    "import_barn_worlds",
    "import_meshes",
    "import_rosmaps",
    "resolve_taskset",
    "shortest_paths",
    "validate_grids",
]
