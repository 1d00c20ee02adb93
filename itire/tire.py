"""The tire file: FRTM ring parameters (the paper's Table 1 names, SI units).

A YAML mapping with keys ``b, h, EI, R, rho, kw, kv, cw, cv, p0, y``. Missing keys take
Table 2 of the paper (numerical tests) with ``p0 = 1 bar`` and ``y = h/2`` (inner liner).
``y`` is the gauge's distance from the ring's neutral axis towards the wheel centre.
An unknown key or a non-physical value is a :class:`~itire.errors.ConfigError` naming
the file and the key.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import yaml

from itire.errors import ConfigError
from itire.fileio import write_atomic

DESCRIPTIONS = {
    "b": "width of the ring, m",
    "h": "thickness of the ring, m",
    "EI": "bending stiffness of the ring, N m^2",
    "R": "mean radius of the ring, m",
    "rho": "density of the ring material, kg/m^3",
    "kw": "radial (normal) sidewall stiffness per unit length, N/m^2",
    "kv": "tangential sidewall stiffness per unit length, N/m^2",
    "cw": "radial damping per unit length, N s/m^2",
    "cv": "tangential damping per unit length, N s/m^2",
    "p0": "inflation pressure, Pa",
    "y": "gauge distance from the neutral axis towards the wheel centre, m",
}


@dataclass(frozen=True, slots=True)
class TireParams:
    """Flexible-ring parameters. Defaults: the paper's Table 2, p0 = 1 bar, y = h/2."""

    b: float = 0.175
    h: float = 0.002
    EI: float = 0.03
    R: float = 0.23
    rho: float = 2000.0
    kw: float = 500_000.0
    kv: float = 100_000.0
    cw: float = 0.0
    cv: float = 0.0
    p0: float = 1.0e5
    y: float | None = None  # None -> h/2

    def __post_init__(self) -> None:
        if self.y is None:
            object.__setattr__(self, "y", self.h / 2.0)
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, int | float) or isinstance(value, bool):
                raise ConfigError(f"{f.name}: expected a number, got {value!r}")
            if not math.isfinite(value):
                raise ConfigError(f"{f.name}: must be finite, got {value!r}")
        positive = ("b", "h", "EI", "R", "rho", "kw", "kv")
        for name in positive:
            if getattr(self, name) <= 0:
                raise ConfigError(f"{name}: must be > 0 ({DESCRIPTIONS[name]}), got {getattr(self, name)!r}")
        for name in ("cw", "cv", "p0"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name}: must be >= 0 ({DESCRIPTIONS[name]}), got {getattr(self, name)!r}")
        if self.y == 0:
            raise ConfigError("y: must be non-zero (a gauge on the neutral axis sees no bending strain)")

    @property
    def A(self) -> float:
        """Cross-section area b*h, m^2."""
        return self.b * self.h

    @property
    def rhoA(self) -> float:
        """Mass per unit length, kg/m."""
        return self.rho * self.b * self.h

    @property
    def sbfe_gain(self) -> float:
        """(kw + kv) / y, the single SBFE gain that strain data can identify, N/m^3."""
        return (self.kw + self.kv) / self.y

    def with_(self, **changes: float) -> TireParams:
        return replace(self, **changes)

    def to_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in asdict(self).items()}


def parse_tire(data: object, source: str = "<tire>") -> TireParams:
    """Validate a mapping into :class:`TireParams`; errors name ``source`` and the key."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping of tire parameters, got {type(data).__name__}")
    known = {f.name for f in fields(TireParams)}
    for key in data:
        if key not in known:
            raise ConfigError(f"{source}: unknown key {key!r} (expected some of: {', '.join(sorted(known))})")
    try:
        return TireParams(**{k: _number(v, k, source) for k, v in data.items()})
    except ConfigError as exc:
        if str(exc).startswith(source):
            raise
        raise ConfigError(f"{source}: {exc}") from None


def _number(value: object, key: str, source: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        try:
            return float(value)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            raise ConfigError(f"{source}: {key}: expected a number, got {value!r}") from None
    return float(value)


def load_tire(path: str | Path | None) -> TireParams:
    """Load a tire file; ``None`` gives the defaults (Table 2)."""
    if path is None:
        return TireParams()
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read tire file: {exc.strerror or exc}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{p}: not valid YAML: {str(exc).splitlines()[0]}") from None
    return parse_tire(data, str(p))


def dump_tire(params: TireParams, path: str | Path, comment: str = "") -> None:
    """Write a tire file (atomically: a temporary file renamed into place)."""
    lines = [f"# {line}" for line in comment.splitlines()] if comment else []
    for key, value in params.to_dict().items():
        lines.append(f"{key}: {value!r}  # {DESCRIPTIONS[key]}")
    write_atomic(path, "\n".join(lines) + "\n")
