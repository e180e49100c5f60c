"""Tracking-benchmark suites: declarative TOML files under ``tasks/tracking/``.

Adding a benchmark case is adding a file. A suite names the env, the objects, the trajectories
(count, length, kind, seed split), the tactile resolutions and point budgets to sweep, the
occlusion bins, and the methods (each a TOML table with a ``kind``).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from vihope.resources import resource_path

__all__ = ["MethodSpec", "TrackingSuite", "load_suite", "METHOD_KINDS"]

METHOD_KINDS = ("checkpoint", "icp", "oracle")


@dataclass(frozen=True)
class MethodSpec:
    """One method of a suite: ``kind`` is checkpoint | icp | oracle; ``params`` the rest of its table.

    ``filter_config``: a JSON of PoseFilterConfig fields tuned for this method (a path under
    ``assets/`` or an absolute one); None = the run's shared filter config.
    """

    name: str
    kind: str
    params: dict[str, Any] = field(default_factory=dict)
    optional: bool = False
    filter_config: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in METHOD_KINDS:
            raise ValueError(f"method {self.name!r}: kind must be one of {METHOD_KINDS}, got {self.kind!r}")


@dataclass(frozen=True)
class TrackingSuite:
    """A validated suite (see ``tasks/tracking/quick.toml`` for a commented example)."""

    name: str
    description: str
    env_id: str
    objects: tuple[str, ...]
    trajectories_per_object: int
    steps: int
    trajectory_kind: str
    seed_split: str
    base_seed: int
    image_size: tuple[int, int]
    tactile_resolutions: tuple[int, ...]
    tactile_point_budgets: tuple[int, ...]
    occlusion_bins: tuple[float, ...]
    methods: tuple[MethodSpec, ...]
    time_series_trajectories: int = 3
    loop_rate_steps: int = 50
    #: extra ``gym.make`` keyword arguments of the suite's env (sensor noise), from :data:`ENV_OPTIONS`.
    env_options: dict[str, Any] = field(default_factory=dict)
    #: trajectories per object the two sweeps (tactile budget, tactile resolution) run on: the first
    #: ones of the main run's; None = all of them. The sweeps re-run every method once per budget and
    #: resolution, so on a large suite they cost many times the main table.
    sweep_trajectories_per_object: int | None = None

    def __post_init__(self) -> None:
        if self.trajectories_per_object < 1:
            raise ValueError(f"suite {self.name}: trajectories_per_object must be >= 1")
        if self.steps < 1:
            raise ValueError(f"suite {self.name}: steps must be >= 1")
        if self.seed_split not in ("val", "test"):
            raise ValueError(f"suite {self.name}: seed_split must be 'val' or 'test' (held out from "
                             f"training), got {self.seed_split!r}")
        if not self.tactile_resolutions:
            raise ValueError(f"suite {self.name}: tactile_resolutions must list at least one resolution")
        edges = list(self.occlusion_bins)
        if len(edges) < 2 or edges != sorted(edges):
            raise ValueError(f"suite {self.name}: occlusion_bins must be >= 2 increasing edges, got {edges}")
        if not self.methods:
            raise ValueError(f"suite {self.name}: no methods")
        n = self.sweep_trajectories_per_object
        if n is not None and (not isinstance(n, int) or isinstance(n, bool) or not 1 <= n <= self.trajectories_per_object):
            raise ValueError(f"suite {self.name}: sweep_trajectories_per_object must be in [1, "
                             f"trajectories_per_object = {self.trajectories_per_object}], got {n!r}; "
                             "leave it out to sweep every trajectory")

    @property
    def sweep_trajectories(self) -> int:
        """Trajectories per object that the sweeps use."""
        n = self.sweep_trajectories_per_object
        return self.trajectories_per_object if n is None else n


_KNOWN_KEYS = {"name", "description", "env_id", "objects", "trajectories_per_object", "steps",
               "trajectory_kind", "seed_split", "base_seed", "image_size", "tactile_resolutions",
               "tactile_point_budgets", "occlusion_bins", "methods", "time_series_trajectories",
               "loop_rate_steps", "env_options", "sweep_trajectories_per_object"}
#: What a suite's ``[env_options]`` table may set (``ViHOPE-InHand-v0`` keyword arguments).
ENV_OPTIONS = ("mask_noise", "depth_noise", "depth_dropout", "tactile_threshold")


def load_suite(name_or_path: str) -> TrackingSuite:
    """Load ``tasks/tracking/<name>.toml`` (or a path to a .toml file) and validate it.

    Raises:
        FileNotFoundError: naming the paths tried. ValueError: unknown keys or bad values.
    """
    p = Path(name_or_path)
    path = p if p.suffix == ".toml" and p.exists() else resource_path("tasks", f"tracking/{name_or_path}.toml")
    raw = tomllib.loads(path.read_text())
    unknown = set(raw) - _KNOWN_KEYS
    if unknown:
        raise ValueError(f"{path}: unknown keys {sorted(unknown)}; allowed: {sorted(_KNOWN_KEYS)}")
    objects = raw.get("objects", "all")
    if objects == "all":
        from vihope_env.objects.ycb_catalog import default_object_names
        objects = default_object_names()
    env_options = dict(raw.get("env_options", {}))
    bad = sorted(set(env_options) - set(ENV_OPTIONS))
    if bad:
        raise ValueError(f"{path}: unknown env_options {bad}; allowed: {list(ENV_OPTIONS)}")
    methods = []
    for m in raw.get("methods", []):
        m = dict(m)
        try:
            name, kind = m.pop("name"), m.pop("kind")
        except KeyError as e:
            raise ValueError(f"{path}: every [[methods]] table needs 'name' and 'kind' ({e} missing)") from e
        optional, filter_config = bool(m.pop("optional", False)), m.pop("filter_config", None)
        if filter_config is not None and not isinstance(filter_config, str):
            raise ValueError(f"{path}: method {name!r}: filter_config must be a path string, got {filter_config!r}")
        methods.append(MethodSpec(name, kind, m, optional, filter_config))
    return TrackingSuite(
        name=raw.get("name", path.stem), description=raw.get("description", ""),
        env_id=raw.get("env_id", "ViHOPE-InHand-v0"), objects=tuple(objects),
        trajectories_per_object=int(raw.get("trajectories_per_object", 2)), steps=int(raw.get("steps", 100)),
        trajectory_kind=raw.get("trajectory_kind", "mixed"), seed_split=raw.get("seed_split", "test"),
        base_seed=int(raw.get("base_seed", 0)), image_size=tuple(raw.get("image_size", (128, 128))),
        tactile_resolutions=tuple(int(r) for r in raw.get("tactile_resolutions", (8,))),
        tactile_point_budgets=tuple(int(b) for b in raw.get("tactile_point_budgets", ())),
        occlusion_bins=tuple(float(x) for x in raw.get("occlusion_bins", (0.0, 0.25, 0.5, 0.75, 1.0))),
        methods=tuple(methods), time_series_trajectories=int(raw.get("time_series_trajectories", 3)),
        loop_rate_steps=int(raw.get("loop_rate_steps", 50)), env_options=env_options,
        sweep_trajectories_per_object=raw.get("sweep_trajectories_per_object"))
