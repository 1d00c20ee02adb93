"""Where the rosettes sit on the wheel: shared by the simulator, the DAQ and the estimators.

A rectangular rosette has three grids: ``circ`` (0 deg, circumferential), ``diag``
(45 deg) and ``lat`` (90 deg, lateral). Channel names are ``<rosette>.<grid>``.

``mount_angle_rad`` is the rosette's angle on the wheel relative to the reference rosette
(``r1``, whose angle from the contact-patch centre is the ``angle_rad`` column of a strain
CSV and the angle reference of the DAQ), positive in the direction of rotation. A gauge at
``mount_angle_rad = a`` is at ``phi = angle_rad + a`` from the patch centre.

``lateral_offset_m`` is the rosette's distance from the tread band's centreline, positive
toward the outboard sidewall (the side facing away from the car), so that one layout serves a
left and a right wheel; :func:`lateral_offset_y_m` mirrors it into ISO 8855 ``y`` (+ left).
A gauge off the centreline sees the band's lateral bending (``docs/lateral.md``).

Default: the paper's prototype (Fig. 22): r1 and r2 in one cross-section, r3 123.75 deg away.
The paper gives no lateral offsets; the default assumes r1 30 mm outboard and r2 30 mm inboard
of the centreline (one cross-section, 60 mm apart on the 175 mm band) and r3 on the centreline.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, model_validator
from pydantic_core import PydanticCustomError

from itire.schema import Num

GRIDS: tuple[str, ...] = ("circ", "diag", "lat")
GRID_ANGLES_DEG = {"circ": 0.0, "diag": 45.0, "lat": 90.0}


@dataclass(frozen=True, slots=True)
class Rosette:
    name: str
    mount_angle_rad: float = 0.0
    grids: tuple[str, ...] = GRIDS
    lateral_offset_m: float = 0.0  # from the band centreline, m, + toward the outboard sidewall

    @property
    def channels(self) -> tuple[str, ...]:
        return tuple(f"{self.name}.{g}" for g in self.grids)


def lateral_offset_y_m(rosette: Rosette, side: Literal["left", "right"]) -> float:
    """The rosette's lateral offset in ISO 8855 ``y`` (m, + to the left of the vehicle).

    Outboard is +y on a left wheel and -y on a right wheel.
    """
    if side == "left":
        return float(rosette.lateral_offset_m)
    if side == "right":
        return -float(rosette.lateral_offset_m)
    raise ValueError(f"side must be 'left' or 'right', got {side!r}")


@dataclass(frozen=True, slots=True)
class SensorLayout:
    rosettes: tuple[Rosette, ...]

    @property
    def channels(self) -> tuple[str, ...]:
        return tuple(c for r in self.rosettes for c in r.channels)

    def rosette(self, name: str) -> Rosette:
        for r in self.rosettes:
            if r.name == name:
                return r
        raise KeyError(name)

    def mount_angle(self, channel: str) -> float:
        """Mounting angle (rad) of the rosette a channel ``<rosette>.<grid>`` belongs to."""
        return self.rosette(channel.split(".", 1)[0]).mount_angle_rad


DEFAULT_LAYOUT = SensorLayout(
    rosettes=(
        Rosette("r1", 0.0, lateral_offset_m=0.030),
        Rosette("r2", 0.0, lateral_offset_m=-0.030),
        Rosette("r3", math.radians(123.75), lateral_offset_m=0.0),
    )
)


# --------------------------------------------------------------------------- YAML schema
# One rosette parser for the configuration (``wheels[].rosettes``) and the scenario (``layout``).
class RosetteSpec(BaseModel):
    """One rosette as written in YAML: ``{name: r3, mount_angle_deg: 123.75, grids: [circ, lat]}``."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    name: Annotated[
        str,
        Field(strict=True, pattern=r"^[A-Za-z0-9_-]+$", max_length=27,
              description="rosette name (letters, digits, _ or -; no '.')"),
    ]  # fmt: skip
    mount_angle_deg: Num | None = Field(None, description="angle from r1 in the direction of rotation, deg")
    mount_angle_rad: Num | None = Field(None, description="the same in rad (give one of the two)")
    grids: Annotated[list[Literal["circ", "diag", "lat"]], Field(min_length=1)] = list(GRIDS)
    lateral_offset_mm: Annotated[Num, Field(ge=-500.0, le=500.0)] = Field(
        0.0, description="distance from the band centreline, mm, + toward the outboard sidewall"
    )

    @model_validator(mode="after")
    def _one_angle(self) -> RosetteSpec:
        if self.mount_angle_deg is not None and self.mount_angle_rad is not None:
            raise PydanticCustomError("two_angles", "give one of mount_angle_deg or mount_angle_rad")
        if len(set(self.grids)) != len(self.grids):
            raise PydanticCustomError("grids", "grids: each grid at most once")
        return self

    def rosette(self) -> Rosette:
        if self.mount_angle_deg is not None:
            angle = math.radians(self.mount_angle_deg)
        else:
            angle = self.mount_angle_rad or 0.0
        return Rosette(self.name, float(angle), tuple(self.grids), float(self.lateral_offset_mm) / 1000.0)


def _unique(specs: list[RosetteSpec]) -> list[RosetteSpec]:
    names = [s.name for s in specs]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise PydanticCustomError("duplicate_rosette", "duplicate rosette {names}", {"names": ", ".join(dup)})
    return specs


#: the YAML list of rosettes (non-empty, distinct names)
Rosettes = Annotated[list[RosetteSpec], Field(min_length=1), AfterValidator(_unique)]


def layout_of(specs: list[RosetteSpec]) -> SensorLayout:
    """The :class:`SensorLayout` of validated :data:`Rosettes`."""
    return SensorLayout(tuple(s.rosette() for s in specs))
