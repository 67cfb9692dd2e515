"""Reading scenario files: TOML (or an equivalent dict) into a validated Scenario.

Files are read with :mod:`tomllib` only, so loading never executes code. Every error names
the file, the key path and, where it can be found, the line; unknown keys get the closest
valid key as a suggestion.
"""

from __future__ import annotations

import difflib
import os
import re
import tomllib
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from models import NoiseModel

from .errors import ScenarioError, ScenarioTypeError
from .events import EVENT_TYPES
from .model import Scenario, Team, Threat
from .zones import NoFlyZone, as_polygon
from .schema import (
    _CONTEXTS,
    _EVENT_FIELDS,
    _HEADER,
    _KIND_EXPECTED,
    _NOISE_FIELDS,
    _RESERVED,
    _SCENARIO_FIELDS,
    _TABLES,
    _TEAM_FIELDS,
    _AREA_FIELDS,
    _THREAT_FIELDS,
    _ZONE_FIELDS,
    _Field,
    _is_number,
    _path_str,
    _short,
    _toml_type,
)


def _line_of(lines: Sequence[str], path: Sequence) -> int | None:
    """1-based line of the key at ``path`` (or of its table header), searched in the raw text ``lines``."""
    if not lines or not path:
        return None
    path = tuple(path)
    if path[0] in _CONTEXTS and len(path) > 1 and isinstance(path[1], int):
        context, rest = path[:2], path[2:]
    elif path[0] in ("noise", "operating_area") and len(path) > 1:
        context, rest = path[:1], path[1:]
    else:
        context, rest = (), path
    key = next((p for p in rest if isinstance(p, str)), None)
    key_re = None if key is None else re.compile(rf"^\s*(?:{re.escape(key)}|\"{re.escape(key)}\"|'{re.escape(key)}')\s*[=.]")
    counters: dict[str, int] = {}
    current: tuple = ()
    seen = not context
    for number, line in enumerate(lines, start=1):
        header = _HEADER.match(line)
        if header:
            name = header.group(2).strip().strip("\"'")
            if header.group(1) == "[[":
                counters[name] = counters.get(name, -1) + 1
                current = (name, counters[name])
            else:
                current = (name,)
            seen = seen or current == context
            if key is None and current == context:
                return number
            if not context and key is not None and name.split(".")[0] == key:
                return number
            continue
        if key_re is not None and current == context and key_re.match(line):
            return number
    if key is not None and not seen:  # inline tables, dotted keys: the first mention anywhere
        anywhere = re.compile(rf"(?:^|[\s{{,.\"'])(?:{re.escape(key)})[\"']?\s*=")
        for number, line in enumerate(lines, start=1):
            if anywhere.search(line.split("#", 1)[0]):
                return number
    return None


def _check_type(error, value, kind: str, path: tuple):
    """``value`` converted to ``kind`` (see ``_KIND_EXPECTED``), or ``error(...)`` raised naming ``path``."""

    def bad(expected: str = _KIND_EXPECTED[kind], at: tuple = path, given=value):
        return error(
            f"{_path_str(at)} must be {expected}, got {_toml_type(given)} {_short(given)}", at, type_error=True
        )

    if isinstance(value, np.ndarray):
        value = value.tolist()
    if kind == "number":
        if not _is_number(value):
            raise bad()
        return float(value)
    if kind == "integer":
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise bad()
        return int(value)
    if kind == "string":
        if not isinstance(value, str):
            raise bad()
        return value
    if kind == "sensors":
        if isinstance(value, str):
            return value
        if not isinstance(value, (list, tuple)):
            raise bad()
        for j, item in enumerate(value):
            if not isinstance(item, str):
                raise bad("a sensor kind string", path + (j,), item)
        return list(value)
    if not isinstance(value, (list, tuple)):
        raise bad()
    if kind == "vector":
        for j, item in enumerate(value):
            if not _is_number(item):
                raise bad("a number", path + (j,), item)
        return [float(v) for v in value]
    if kind == "point":
        return _check_point(error, value, path)
    if kind == "points":
        return [_check_point(error, row, path + (j,)) for j, row in enumerate(value)]
    raise AssertionError(kind)  # unreachable: kinds are fixed above

def _check_point(error, value, path: tuple) -> list[float]:
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if not isinstance(value, (list, tuple)):
        raise error(
            f"{_path_str(path)} must be {_KIND_EXPECTED['point']}, got {_toml_type(value)} {_short(value)}",
            path,
            type_error=True,
        )
    if len(value) != 2:
        raise error(f"{_path_str(path)} must be a point [x, y] of 2 numbers, got {len(value)} values", path)
    for j, item in enumerate(value):
        if not _is_number(item):
            raise error(
                f"{_path_str(path + (j,))} must be a number, got {_toml_type(item)} {_short(item)}",
                path + (j,),
                type_error=True,
            )
    return [float(v) for v in value]


MAX_NESTING = 8
"""Deepest nesting of tables and arrays a scenario may have (a point in a list of tables is 4)."""


def _too_deep(document, limit: int = MAX_NESTING) -> tuple | None:
    """The key path of the first value nested more than ``limit`` levels deep, else None.

    Iterative, so a document nested 100 000 levels deep is measured without recursion.
    """
    stack: list[tuple[Any, tuple, int]] = [(document, (), 0)]
    while stack:
        value, path, depth = stack.pop()
        if isinstance(value, Mapping):
            children = ((key, item) for key, item in value.items())
        elif isinstance(value, (list, tuple)):
            children = enumerate(value)
        else:
            continue
        if depth >= limit:
            keyed = [i for i, part in enumerate(path) if isinstance(part, str)]
            return path[: keyed[-1] + 1] if keyed else path
        stack.extend((item, path + (key,), depth + 1) for key, item in children)
    return None


def _deep_value(text: str, limit: int = MAX_NESTING) -> tuple[int, str] | None:
    """``(line, key)`` of the first value whose arrays or inline tables nest deeper than ``limit``.

    A light scan of the TOML text (strings and comments skipped, table headers ignored),
    used only to locate what :mod:`tomllib` could not read for recursion depth.
    """
    depth, key, line, i, n = 0, "", 1, 0, len(text)
    line_start = 0
    while i < n:
        c = text[i]
        if c == "\n":
            line += 1
            line_start = i + 1
        elif c == "#":
            while i < n and text[i] != "\n":
                i += 1
            continue
        elif c in "\"'":
            quote = text[i : i + 3] if text[i : i + 3] in ('"""', "'''") else c
            i += len(quote)
            while i < n and not text.startswith(quote, i):
                if text[i] == "\n":
                    line += 1
                i += 2 if (text[i] == "\\" and quote[0] == '"') else 1
            i += len(quote)
            continue
        elif depth == 0 and c == "[" and not text[line_start:i].strip():
            while i < n and text[i] != "\n":  # a table header
                i += 1
            continue
        elif c in "[{":
            if depth == 0:
                key = text[line_start:i].split("=")[0].strip()
            depth += 1
            if depth > limit:
                return line, key
        elif c in "]}":
            depth = max(depth - 1, 0)
        i += 1
    return None


class _Loader:
    """Turns a parsed TOML document (or an equivalent dict) into a validated Scenario."""

    def __init__(self, source: str, text: str | None = None):
        self.source = source
        self.lines = text.splitlines() if text is not None else []
        self.written: dict[tuple, dict[str, str]] = {}  # context -> {field: key as written}

    def line_of(self, path: Sequence) -> int | None:
        return _line_of(self.lines, path)

    def error(self, reason: str, path: Sequence, *, type_error: bool = False) -> ScenarioError:
        cls = ScenarioTypeError if type_error else ScenarioError
        return cls(reason, file=self.source, field=_path_str(path) or None, line=self.line_of(path))

    # ---- structure

    def check_keys(self, table: Mapping, context: tuple, specs: Sequence[_Field], tables: Sequence[str] = ()) -> None:
        valid = [form.key for spec in specs for form in spec.forms] + list(tables)
        for key in table:
            if key in valid:
                continue
            path = context + (key,)
            if not isinstance(key, str):
                raise self.error(f"keys must be strings, got {_short(key)} in {_path_str(context) or 'the top level'}", context)
            if not context and key in _RESERVED:
                raise self.error(
                    f"{key!r} is reserved for {_RESERVED[key]} in a future version of the format and is not "
                    f"supported yet",
                    path,
                )
            close = difflib.get_close_matches(key, valid, n=1, cutoff=0.6)
            hint = f"did you mean {close[0]!r}?" if close else f"valid keys here: {', '.join(valid)}"
            raise self.error(f"unknown key {_path_str(path)!r}; {hint}", path)

    def read_fields(self, table: Mapping, context: tuple, specs: Sequence[_Field]) -> dict[str, Any]:
        """Type-check and convert the fields of one table to SI; remember the keys as written."""
        values: dict[str, Any] = {}
        written = self.written.setdefault(context, {})
        for spec in specs:
            present = [form for form in spec.forms if form.key in table]
            if len(present) > 1:
                keys = " and ".join(form.key for form in present)
                raise self.error(
                    f"{_path_str(context + (spec.target,))} is given twice ({keys}); give only one form",
                    context + (present[1].key,),
                )
            if not present:
                if spec.required:
                    forms = " or ".join(f"{f.key} ({f.unit})" if f.unit else f.key for f in spec.forms)
                    where = _path_str(context) or "the top level"
                    raise ScenarioError(
                        f"missing required key {spec.target!r} in {where}: give {forms}",
                        file=self.source,
                        field=_path_str(context + (spec.target,)),
                        line=self.line_of(context),
                    )
                continue
            form = present[0]
            written[spec.target] = form.key
            value = _check_type(self.error, table[form.key], spec.kind, context + (form.key,))
            if form.factor != 1.0:
                value = value * form.factor if spec.kind == "number" else np.asarray(value, dtype=float) * form.factor
            values[spec.target] = value
        return values

    def table(self, value, path: tuple) -> Mapping:
        if not isinstance(value, Mapping):
            raise self.error(f"{_path_str(path)} must be a table, got {_toml_type(value)} {_short(value)}", path, type_error=True)
        return value

    def array_of_tables(self, value, path: tuple) -> list[Mapping]:
        if not isinstance(value, (list, tuple)):
            raise self.error(
                f"{_path_str(path)} must be an array of tables ([[{path[-1]}]]), got {_toml_type(value)} {_short(value)}",
                path,
                type_error=True,
            )
        return [self.table(item, path + (i,)) for i, item in enumerate(value)]

    # ---- building, with the dataclasses' own errors given a location

    def build(self, cls: Callable, values: Mapping, context: tuple, specs: Sequence[_Field]):
        try:
            return cls(**values)
        except (ValueError, TypeError) as exc:
            raise self.locate(exc, context, specs) from exc

    def locate(self, exc: Exception, context: tuple, specs: Sequence[_Field]) -> ScenarioError:
        message = str(exc)
        targets = {spec.target for spec in specs}
        path: tuple = context
        match = re.match(r"(?:(teams|threats|events)\[(\d+)\]\.)?([A-Za-z_]\w*)", message)
        if match and match.group(1):  # a Scenario-level message naming its own context
            path = (match.group(1), int(match.group(2)))
            written = self.written.get(path, {})
            field = match.group(3)
            if field in written:
                path += (written[field],)
        elif match and match.group(3) in targets:
            field = match.group(3)
            written = self.written.get(context, {})
            key = written.get(field, field)
            path = context + (key,)
            if context:
                message = f"{_path_str(context)}.{message}"
            if key != field:
                message += f" (after unit conversion; given as {_path_str(context + (key,))})"
        elif context:
            message = f"{_path_str(context)}: {message}"
        cls = ScenarioTypeError if isinstance(exc, TypeError) else ScenarioError
        return cls(message, file=self.source, field=_path_str(path) or None, line=self.line_of(path))

    def scenario(self, document) -> Scenario:
        if not isinstance(document, Mapping):
            raise ScenarioTypeError(
                f"a scenario must be a table (mapping), got {_toml_type(document)}", file=self.source
            )
        deep = _too_deep(document)
        if deep is not None:
            where = _path_str(deep) or "the document"
            raise self.error(
                f"{where} is nested more than {MAX_NESTING} levels deep (tables and arrays); "
                f"the deepest key of a scenario, a point in [[teams]], is 4 levels down",
                deep,
            )
        try:
            return self._scenario(document)
        except RecursionError:  # pragma: no cover - the depth check above keeps recursion shallow
            raise ScenarioError("nested too deeply to check", file=self.source) from None

    def _scenario(self, document: Mapping) -> Scenario:
        self.check_keys(document, (), _SCENARIO_FIELDS, tuple(_TABLES))
        top = self.read_fields(document, (), _SCENARIO_FIELDS)

        if "noise" not in document:
            raise self.error("missing required table [noise] (sigma_aoa, sigma_tdoa, sigma_sc, gamma, scan_rate)", ())
        noise_table = self.table(document["noise"], ("noise",))
        self.check_keys(noise_table, ("noise",), _NOISE_FIELDS)
        noise = self.build(NoiseModel, self.read_fields(noise_table, ("noise",), _NOISE_FIELDS), ("noise",), _NOISE_FIELDS)

        if "teams" not in document:
            raise self.error("missing required array of tables [[teams]]: a scenario needs at least one team", ())
        team_tables = self.array_of_tables(document["teams"], ("teams",))
        if not team_tables:
            raise self.error("teams must hold at least one team, got none", ("teams",))
        teams = []
        for i, table in enumerate(team_tables):
            context = ("teams", i)
            self.check_keys(table, context, _TEAM_FIELDS)
            teams.append(self.build(Team, self.read_fields(table, context, _TEAM_FIELDS), context, _TEAM_FIELDS))

        threats = []
        for l, table in enumerate(self.array_of_tables(document.get("threats", []), ("threats",))):
            context = ("threats", l)
            self.check_keys(table, context, _THREAT_FIELDS)
            threats.append(self.build(Threat, self.read_fields(table, context, _THREAT_FIELDS), context, _THREAT_FIELDS))

        zones = []
        for z, table in enumerate(self.array_of_tables(document.get("no_fly_zones", []), ("no_fly_zones",))):
            context = ("no_fly_zones", z)
            self.check_keys(table, context, _ZONE_FIELDS)
            zones.append(self.build(NoFlyZone, self.read_fields(table, context, _ZONE_FIELDS), context, _ZONE_FIELDS))

        area = None
        if "operating_area" in document:
            context = ("operating_area",)
            table = self.table(document["operating_area"], context)
            self.check_keys(table, context, _AREA_FIELDS)
            values = self.read_fields(table, context, _AREA_FIELDS)
            try:
                area = as_polygon("operating_area", values["vertices"])
            except (ValueError, TypeError) as exc:
                raise self.locate(exc, context, _AREA_FIELDS) from exc

        events = [
            self.event(table, ("events", e))
            for e, table in enumerate(self.array_of_tables(document.get("events", []), ("events",)))
        ]

        return self.build(
            Scenario,
            dict(top, teams=tuple(teams), threats=tuple(threats), noise=noise, events=tuple(events), no_fly_zones=tuple(zones), operating_area=area),
            (),
            _SCENARIO_FIELDS,
        )

    def event(self, table: Mapping, context: tuple):
        """One ``[[events]]`` table: its ``type`` picks the event class and its keys."""
        types = tuple(EVENT_TYPES)
        if "type" not in table:
            raise ScenarioError(
                f"missing required key 'type' in {_path_str(context)}: give one of {', '.join(map(repr, types))}",
                file=self.source,
                field=_path_str(context + ("type",)),
                line=self.line_of(context),
            )
        kind = _check_type(self.error, table["type"], "string", context + ("type",))
        if kind not in EVENT_TYPES:
            close = difflib.get_close_matches(kind, types, n=1, cutoff=0.6)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise self.error(f"{_path_str(context + ('type',))} must be one of {types}, got {kind!r}{hint}", context + ("type",))
        specs = _EVENT_FIELDS[kind]
        self.check_keys(table, context, specs, ("type",))
        return self.build(EVENT_TYPES[kind], self.read_fields(table, context, specs), context, specs)


# --------------------------------------------------------------------------------------------
# public loading and writing


def scenario_from_dict(d: Mapping[str, Any], source: str = "<dict>") -> Scenario:
    """Build a :class:`Scenario` from a dictionary laid out like a scenario file.

    The same keys, unit suffixes and checks as :func:`load_scenario` (which is this function
    applied to the parsed TOML file).

    Parameters
    ----------
    d : mapping
        Top-level keys, ``"noise"`` (mapping), ``"teams"``, ``"threats"`` and ``"events"``
        (lists of mappings), as in ``docs/scenario-format.md``.
    source : str
        Name used in error messages in place of a file name.

    Raises
    ------
    ScenarioError
        Unknown or missing keys, wrong types, both unit forms of one quantity, or a value the
        dataclasses reject; the error names ``source`` and the key path.
    """
    return _Loader(source).scenario(d)


def load_scenario(path: str | os.PathLike) -> Scenario:
    """Read and validate a TOML scenario file.

    Parameters
    ----------
    path : str or path-like
        The ``.toml`` file (format: ``docs/scenario-format.md``).

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        Invalid TOML, unknown keys (with the closest valid key suggested), wrong types,
        missing keys or invalid values; the message names the file, the key path and, where
        it can be found, the line.
    TypeError
        ``path`` is not a file name.
    OSError
        The file cannot be read.
    """
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"path must be a file name (str or path-like), got {type(path).__name__} {_short(path)}")
    source = os.fspath(path)
    if not isinstance(source, str):
        raise TypeError(f"path must be a file name (str or path-like), got {type(path).__name__} {_short(path)}")
    with open(path, "rb") as fh:
        raw = fh.read()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"not UTF-8 text (TOML files are UTF-8): {exc}", file=source) from exc
    try:
        document = tomllib.loads(text)
    except RecursionError:
        where = _deep_value(text)
        line, key = where if where is not None else (None, "")
        raise ScenarioError(
            f"invalid TOML: {'the value of ' + repr(key) if key else 'a value'} nests arrays or inline tables "
            f"too deeply to read (a scenario nests at most {MAX_NESTING} levels)",
            file=source,
            field=key or None,
            line=line,
        ) from None
    except tomllib.TOMLDecodeError as exc:
        match = re.search(r"at line (\d+)", str(exc))
        raise ScenarioError(
            f"invalid TOML: {exc}", file=source, line=int(match.group(1)) if match else None
        ) from exc
    return _Loader(source, text).scenario(document)

