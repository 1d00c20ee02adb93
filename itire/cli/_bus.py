"""python-can's bus options on the command line (``itire run``, ``itire simulate``).

:func:`add_bus_arguments` adds python-can's own group (:func:`can.cli.add_bus_arguments`:
``-i/--interface``, ``-c/--channel``, ``-b/--bitrate``, ``--fd``, ``--data-bitrate``,
``--timing``, ``--bus-kwargs KEY=VALUE ...``); :func:`bus_factory` opens buses through
:func:`can.cli.create_bus_from_namespace` with what the command line gave laid over a base
(the configuration's ``bus:`` section for ``itire run``). Only the bus options are handed to
python-can, so its error text never shows another option (a database URL, say).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Mapping
from typing import Any

#: the namespace attributes :func:`can.cli.add_bus_arguments` may set
BUS_OPTIONS = ("channel", "interface", "bitrate", "fd", "data_bitrate", "timing", "bus_kwargs")


def add_bus_arguments(parser: argparse.ArgumentParser, title: str) -> None:
    """python-can's bus group; its help texts' reStructuredText quotes become plain quotes."""
    import can.cli

    before = set(map(id, parser._actions))
    can.cli.add_bus_arguments(parser, group_title=title)
    for action in parser._actions:
        if id(action) not in before and action.help:
            action.help = action.help.replace("`", "'")


def given(args: argparse.Namespace) -> dict[str, Any]:
    """The bus options present on the command line (python-can leaves absent ones out)."""
    return {k: getattr(args, k) for k in BUS_OPTIONS if k in args}


def bus_factory(args: argparse.Namespace, base: Mapping[str, Any] | None = None) -> Callable[[], Any]:
    """A callable opening a new bus: ``base`` kwargs overridden by the command line's bus options.

    The bus's own exceptions (``can.CanError``, ``OSError``, ``ValueError``, ``ImportError``)
    come through unchanged, so the reader's reconnect logic sees what it knows.
    """
    import can.cli

    ns = argparse.Namespace(**given(args))
    kwargs = dict(base or {})

    def factory():
        try:
            return can.cli.create_bus_from_namespace(ns, **kwargs)
        except argparse.ArgumentError as exc:  # python-can wraps whatever can.Bus raised
            if exc.__cause__ is not None:
                raise exc.__cause__ from None
            raise

    return factory


def with_bus_options(config, args: argparse.Namespace):
    """``config`` whose ``bus:`` section has the command line's bus options laid over it (what
    the service logs and stores then names the bus in use); ``--timing`` (a python-can
    ``BitTiming``, not a plain value) stays on the command line, for :func:`bus_factory`."""
    import dataclasses
    from types import MappingProxyType

    over = given(args)
    over.pop("timing", None)
    extra = over.pop("bus_kwargs", {})
    if not over and not extra:
        return config
    bus = dataclasses.replace(config.bus, kwargs=MappingProxyType({**config.bus.kwargs, **extra, **over}))
    return dataclasses.replace(config, bus=bus)


def describe(args: argparse.Namespace, base: Mapping[str, Any] | None = None) -> str:
    """``interface:channel`` of the bus the options select (for messages; no other kwargs)."""
    merged = {**dict(base or {}), **given(args)}
    return f"{merged.get('interface', '?')}:{merged.get('channel', '?')}"


def parse_bus_spec(spec: str) -> dict[str, str]:
    """``INTERFACE:CHANNEL`` (``itire simulate --bus``, e.g. ``socketcan:vcan0``) -> bus options."""
    interface, sep, channel = spec.partition(":")
    if not sep or not interface or not channel:
        raise ValueError(f"--bus: expected INTERFACE:CHANNEL (e.g. socketcan:vcan0), got {spec!r}")
    return {"interface": interface, "channel": channel}
