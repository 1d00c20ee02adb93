"""Record builders shared by the tests (``tests/`` is on ``sys.path``: ``from builders import ...``)."""

from __future__ import annotations

from itire.records import FLAG_SATURATED, Estimate


def storage_estimate(i: int, wheel: str = "w1", channel: str = "fused", fz: float = 3000.0) -> Estimate:
    """Revolution ``i`` as the storage tests store it: every column filled, Fz ``fz + i`` N, Fx
    varying, a NaN residual every 5th revolution and the ``saturated`` flag every 11th (so NaN and
    flags make the round trip through the database)."""
    return Estimate(
        revolution=i,
        channel=channel,
        t_start_s=i * 0.1,
        t_end_s=i * 0.1 + 0.1,
        fz_n=fz + i,
        fx_n=-50.0 + (i % 7),
        speed_mps=14.0,
        method="frtm",
        patch_half_angle_rad=0.2,
        contact_length_m=0.09,
        residual_ue=float("nan") if i % 5 == 0 else 3.0,
        flags=FLAG_SATURATED if i % 11 == 0 else 0,
        wheel=wheel,
        t_peak_s=i * 0.1 + 0.05,
    )
