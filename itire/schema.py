"""One schema library for every YAML input: pydantic v2 types, the YAML reader, error lines.

The configuration (:mod:`itire.config`), the tire file (:mod:`itire.tire`), the scenario
(:mod:`itire.simulator.scenario`), the alert rules (:mod:`itire.health`) and the
``estimator``/``storage``/``publish`` sections are pydantic models or pydantic dataclasses
(frozen, ``extra="forbid"``): adding a key is one annotated line in the model. This module
holds what they share:

* numeric types that refuse booleans (``h: true`` is not 1.0), strings and non-finite values
  (:data:`Num`, :data:`Int` and their bounded variants);
* :data:`SETTINGS`, the pydantic configuration of every settings dataclass;
* :func:`validate`: runs a model on parsed data and turns *all* its errors into one
  :class:`~itire.errors.ConfigError`, one line per error with its key path
  (``itire.yaml: wheels.0.bridge.gauge_factor: Input should be greater than 0, got -2.1``);
* :func:`load_yaml`: reads a YAML file as one clean error on every failure (unreadable,
  not UTF-8, not YAML, nested too deeply). Its loader also reads ``1e5`` as a number
  (YAML 1.1 wants ``1.0e+5``).
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, TypeVar

import yaml
from pydantic import ConfigDict, Field, TypeAdapter, ValidationError

from itire.errors import ConfigError

T = TypeVar("T")

#: pydantic configuration of the settings dataclasses: unknown keys are errors
SETTINGS = ConfigDict(extra="forbid", validate_default=False)

#: a finite number (an integer is fine; a boolean, a string, NaN or inf are not)
Num = Annotated[float, Field(strict=True, allow_inf_nan=False)]
PosNum = Annotated[Num, Field(gt=0)]
NonNegNum = Annotated[Num, Field(ge=0)]
#: an integer (not a boolean, not 2.0)
Int = Annotated[int, Field(strict=True)]
PosInt = Annotated[Int, Field(ge=1)]
NonNegInt = Annotated[Int, Field(ge=0)]
#: a non-empty string
Name = Annotated[str, Field(strict=True, min_length=1)]

#: deepest nesting a YAML input may have (the files we read are 4-5 levels deep)
MAX_DEPTH = 64
#: largest YAML input read, bytes
MAX_BYTES = 16 << 20


def plain(value: Any) -> str:
    """A value as a person writes it: ``0.001``, not ``np.float64(0.001)``; strings quoted."""
    if hasattr(value, "item") and getattr(value, "ndim", None) == 0:
        value = value.item()  # numpy scalar -> Python
    if isinstance(value, str):
        return repr(value if len(value) <= 60 else value[:57] + "...")
    if value is None or isinstance(value, bool | int | float):
        return repr(value)
    return type(value).__name__


def _loc(loc: tuple) -> str:
    parts = [str(p) for p in loc if not (isinstance(p, str) and p.startswith("function-"))]
    return ".".join(parts)


def error_lines(exc: ValidationError, source: str = "", prefix: str = "") -> list[str]:
    """One line per error: ``source: key.path: message, got value``."""
    lines = []
    for err in exc.errors(include_url=False):
        where = _loc(err.get("loc", ()))
        if prefix:
            where = f"{prefix}.{where}" if where else prefix
        msg = err.get("msg", "invalid")
        kind = err.get("type", "")
        if kind in ("extra_forbidden", "unexpected_keyword_argument"):
            msg = "unknown key"
        elif kind in ("missing", "missing_argument"):
            msg = "missing key"
        elif "input" in err and kind not in ("dataclass_type", "model_type", "dict_type"):
            got = err["input"]
            if not isinstance(got, Mapping | list | tuple) and not type(got).__name__ == "ArgsKwargs":
                msg = f"{msg}, got {plain(got)}"
        elif kind in ("dataclass_type", "model_type", "dict_type", "model_attributes_type"):
            msg = f"expected a mapping, got {type(err.get('input')).__name__}"
        head = f"{source}: " if source else ""
        lines.append(f"{head}{where}: {msg}" if where else f"{head}{msg}")
    return lines


def validate(type_: type[T] | Any, data: Any, source: str = "", prefix: str = "", context=None) -> T:
    """Validate ``data`` as ``type_`` (a pydantic model, dataclass or any annotation).

    Raises
    ------
    ConfigError
        Every error at once, one line each, naming ``source`` and the key path.
    """
    try:
        return _adapter(type_).validate_python(data, context=context)
    except ValidationError as exc:
        raise ConfigError("\n".join(error_lines(exc, source, prefix))) from None
    except RecursionError:
        raise ConfigError(f"{source}: nested too deeply") from None


_ADAPTERS: dict[Any, TypeAdapter] = {}


def _adapter(type_: Any) -> TypeAdapter:
    try:
        return _ADAPTERS[type_]
    except (KeyError, TypeError):
        pass
    ta = TypeAdapter(type_)
    try:
        _ADAPTERS[type_] = ta
    except TypeError:
        pass
    return ta


def json_schema(type_: Any) -> dict:
    """The JSON Schema of a model (what an editor uses to complete and check the YAML)."""
    return _adapter(type_).json_schema()


# --------------------------------------------------------------------------- YAML
class _Loader(yaml.SafeLoader):
    """SafeLoader that reads ``1e5`` and ``-2E-3`` as numbers and refuses deep nesting."""

    def compose_node(self, parent, index):  # noqa: D401 - PyYAML hook
        depth = getattr(self, "_itire_depth", 0)
        if depth > MAX_DEPTH:
            mark = self.peek_event().start_mark
            raise yaml.YAMLError(f"nested deeper than {MAX_DEPTH} levels (line {mark.line + 1})")
        self._itire_depth = depth + 1
        try:
            return super().compose_node(parent, index)
        finally:
            self._itire_depth = depth


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


def parse_yaml(text: str, source: str) -> Any:
    """Parse YAML text; every failure is one :class:`ConfigError` line naming ``source``."""
    try:
        return yaml.load(text, Loader=_Loader)  # noqa: S506 - a SafeLoader subclass
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark
        at = f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""
        raise ConfigError(f"{source}: not valid YAML{at}: {exc.problem or exc}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{source}: not valid YAML: {str(exc).splitlines()[0]}") from None
    except RecursionError:
        raise ConfigError(f"{source}: not valid YAML: nested too deeply") from None


def read_text(
    path: str | Path, what: str, error: type[Exception] = ConfigError, limit: int = MAX_BYTES
) -> str:
    """Read a UTF-8 text file; unreadable, too large or not UTF-8 is one ``error`` line."""
    p = Path(path)
    try:
        if p.is_dir():
            raise error(f"{p}: cannot read {what}: is a directory")
        with p.open("rb") as fh:
            raw = fh.read(limit + 1)
    except OSError as exc:
        raise error(f"{p}: cannot read {what}: {exc.strerror or exc}") from None
    if len(raw) > limit:
        raise error(f"{p}: {what} larger than {limit >> 20} MiB")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise error(f"{p}: {what} is not UTF-8 text (byte {exc.start}, line {line})") from None


def load_yaml(path: str | Path, what: str, source: str | None = None) -> Any:
    """Read and parse a YAML file (see :func:`read_text` and :func:`parse_yaml`)."""
    return parse_yaml(read_text(path, what), str(path) if source is None else source)
