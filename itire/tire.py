"""The tire file: FRTM ring parameters (the paper's Table 1 names, SI units).

A YAML mapping with keys ``b, h, EI, R, rho, kw, kv, cw, cv, p0, y`` and the out-of-plane
keys ``EIy, ky, kby`` (the lateral model, ``itire.physics.lateral`` and ``docs/lateral.md``).
Missing keys take Table 2 of the paper (numerical tests) with ``p0 = 1 bar`` and ``y = h/2`` (inner liner).
``y`` is the gauge's distance from the ring's neutral axis towards the wheel centre.

Every value must be a number (not ``true``, not a string) within its plausible range:

======  ==========================================  ====================  ===========
key     meaning                                      accepted range        default
======  ==========================================  ====================  ===========
b       width of the ring, m                         0.01 .. 1             0.175
h       thickness of the ring, m                     1e-4 .. 0.05          0.002
EI      bending stiffness of the ring, N m^2         1e-4 .. 1e4           0.03
R       mean radius of the ring, m                   0.05 .. 2             0.23
rho     density of the ring material, kg/m^3         100 .. 20000          2000
kw      radial sidewall stiffness, N/m^2             100 .. 1e9            5e5
kv      tangential sidewall stiffness, N/m^2         100 .. 1e9            1e5
cw      radial damping, N s/m^2                      0 .. 1e6              0
cv      tangential damping, N s/m^2                  0 .. 1e6              0
p0      inflation pressure, Pa                       0 .. 5e6 (50 bar)     1e5
y       gauge offset from the neutral axis, m        0 < abs(y) <= 0.05    h/2
EIy     lateral bending stiffness of the band, N m^2 0.01 .. 1e5           230
ky      lateral sidewall stiffness, N/m^2            100 .. 1e9            2e5
kby     lateral bristle stiffness, N/m^2             1e3 .. 1e10           4e6
======  ==========================================  ====================  ===========

The lateral defaults are assumptions, not the paper's (it gives no out-of-plane data):
``EIy = EI (b/h)^2`` (the belt bent within its own surface, with the modulus Table 2's ``EI``
implies), ``ky`` such that the tire's lateral stiffness at the contact is of the order of
100 N/mm, the figure tire tests report for 13-inch Formula Student slicks, and ``kby`` such
that the cornering stiffness of a rigid carcass at 500 N is about 19 Fz per rad, in the
15-30 per rad range of such tires' test data. ``docs/lateral.md`` gives the reasoning.

The ranges are wide on purpose (a Formula Student slick to a truck tire); a value outside
is a unit mistake (``R: 230`` in mm, ``p0: 1`` in bar) or a typo, and numbers beyond them
drive the model into overflow or singular matrices. Unknown keys and values outside
the ranges are one :class:`~itire.errors.ConfigError` listing every bad key
(``car.yaml: R: Input should be less than or equal to 2, got 1000000``).
``docs/input-ranges.md`` lists the ranges of every input.
"""

from __future__ import annotations

from dataclasses import asdict, replace
from pathlib import Path
from typing import Annotated

from pydantic import Field, ValidationError, model_validator
from pydantic.dataclasses import dataclass
from pydantic_core import PydanticCustomError

from itire.errors import ConfigError, InputError
from itire.fileio import write_atomic
from itire.schema import SETTINGS, Num, error_lines, load_yaml, validate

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
    "EIy": "lateral bending stiffness of the band (within its own surface), N m^2",
    "ky": "lateral sidewall stiffness per unit length, N/m^2",
    "kby": "lateral bristle stiffness per unit patch length, N/m^2",
}

#: accepted range of each key (inclusive), see the module docstring
RANGES: dict[str, tuple[float, float]] = {
    "b": (0.01, 1.0),
    "h": (1e-4, 0.05),
    "EI": (1e-4, 1e4),
    "R": (0.05, 2.0),
    "rho": (100.0, 20000.0),
    "kw": (100.0, 1e9),
    "kv": (100.0, 1e9),
    "cw": (0.0, 1e6),
    "cv": (0.0, 1e6),
    "p0": (0.0, 5e6),
    "y": (-0.05, 0.05),
    "EIy": (0.01, 1e5),
    "ky": (100.0, 1e9),
    "kby": (1e3, 1e10),
}


def _p(key: str):
    lo, hi = RANGES[key]
    return Field(ge=lo, le=hi, description=f"{DESCRIPTIONS[key]} ({lo:g} .. {hi:g})")


@dataclass(frozen=True, slots=True, config=SETTINGS)
class TireParams:
    """Flexible-ring parameters. Defaults: the paper's Table 2, p0 = 1 bar, y = h/2.

    Validated on construction (ranges in the module docstring); ``with_`` re-validates.
    """

    b: Annotated[Num, _p("b")] = 0.175
    h: Annotated[Num, _p("h")] = 0.002
    EI: Annotated[Num, _p("EI")] = 0.03
    R: Annotated[Num, _p("R")] = 0.23
    rho: Annotated[Num, _p("rho")] = 2000.0
    kw: Annotated[Num, _p("kw")] = 500_000.0
    kv: Annotated[Num, _p("kv")] = 100_000.0
    cw: Annotated[Num, _p("cw")] = 0.0
    cv: Annotated[Num, _p("cv")] = 0.0
    p0: Annotated[Num, _p("p0")] = 1.0e5
    y: Annotated[Num | None, _p("y")] = None  # None -> h/2
    EIy: Annotated[Num, _p("EIy")] = 230.0
    ky: Annotated[Num, _p("ky")] = 200_000.0
    kby: Annotated[Num, _p("kby")] = 4.0e6

    @model_validator(mode="after")
    def _gauge_offset(self) -> TireParams:
        if self.y is None:
            object.__setattr__(self, "y", self.h / 2.0)
        if self.y == 0:
            raise PydanticCustomError(
                "gauge_on_neutral_axis",
                "y must be non-zero (a gauge on the neutral axis sees no bending strain)",
            )
        return self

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
        """A copy with ``changes`` (validated: a value out of range is a :class:`ConfigError`)."""
        try:
            return replace(self, **{k: None if v is None else float(v) for k, v in changes.items()})
        except ValidationError as exc:
            raise ConfigError("; ".join(error_lines(exc, "tire"))) from None

    def to_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in asdict(self).items()}


def parse_tire(data: object, source: str = "<tire>") -> TireParams:
    """Validate a mapping into :class:`TireParams`; every error names ``source`` and the key."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping of tire parameters, got {type(data).__name__}")
    return validate(TireParams, data, source)


def load_tire(path: str | Path | None) -> TireParams:
    """Load a tire file; ``None`` gives the defaults (Table 2)."""
    if path is None:
        return TireParams()
    return parse_tire(load_yaml(path, "tire file"), str(path))


def dump_tire(params: TireParams, path: str | Path, comment: str = "") -> None:
    """Write a tire file (atomically: a temporary file renamed into place)."""
    lines = [f"# {line}" for line in comment.splitlines()] if comment else []
    for key, value in params.to_dict().items():
        lines.append(f"{key}: {value!r}  # {DESCRIPTIONS[key]}")
    try:
        write_atomic(path, "\n".join(lines) + "\n")
    except OSError as exc:
        raise InputError(f"{path}: cannot write the tire file: {exc.strerror or exc}") from None
