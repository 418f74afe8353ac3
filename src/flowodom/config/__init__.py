"""The configuration: every key, its default, its meaning and its domain (`schema.SCHEMA`).

Precedence, lowest first: the defaults, the log's own `meta.toml`, each `--config FILE` (or
configuration given in Python) in order, then each `--set section.key=value`. Unknown sections
or keys are an error, so a typo never silently does nothing; a value outside its key's domain
is an error too. `flowodom config` prints the table as commented TOML.

A resolved configuration is a `Config`: read-only, `cfg["speed"]["scale"]` or
`cfg.speed.scale`, a misspelt section or key raising at once; `cfg.replace(...)` makes a
changed copy. It remembers which keys were set above the defaults (`explicit`), so that
`run(log, config)` can put a configuration built without the log over the log's own settings
instead of replacing them.
"""

from __future__ import annotations

import datetime as dt
import math
import tomllib
from collections.abc import Iterable, Iterator, Mapping, Sequence
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..errors import ConfigError
from ..geomag import parse_date
from .key import DATE
from .schema import RENAMED, SCHEMA, Key
from .toml_file import cut, read_toml, toml_limit

if TYPE_CHECKING:
    from ..log import Log

__all__ = [
    "SCHEMA",
    "Config",
    "ConfigLayer",
    "Key",
    "Section",
    "build_config",
    "coerce",
    "default_config",
    "for_log",
    "key_error",
    "named",
    "parse_set",
    "parse_value",
    "read_toml",
    "render_toml",
    "show",
    "source_of",
]


def show(v: Any) -> str:
    """A value as a user reads it: numbers plainly (never `np.float64(2.5)`), text quoted."""
    if hasattr(v, "dtype") and getattr(v, "ndim", 1) == 0:
        v = v.item()  # numpy scalars as Python numbers
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(float(v))
    if isinstance(v, int):
        return str(int(v))
    if isinstance(v, list | tuple):
        return "[" + ", ".join(show(x) for x in v) + "]"
    return repr(v)


@cache
def _interval(domain: str) -> tuple[float, bool, float, bool]:
    """'[0, inf)' -> (0.0, closed, inf, open)."""
    lo_s, _, hi_s = domain[1:-1].partition(",")
    return float(lo_s), domain[0] == "[", float(hi_s), domain[-1] == "]"


def _in_domain(x: float, domain: str) -> bool:
    lo, lo_closed, hi, hi_closed = _interval(domain)
    return (lo <= x if lo_closed else lo < x) and (x <= hi if hi_closed else x < hi)


def _number(name: str, x: Any, where: str, integer: bool, nan_ok: bool, domain: str | None) -> Any:
    if isinstance(x, bool) or not isinstance(x, int | float):
        raise ConfigError(where, f"{name} must be a number, got {show(x)}")
    if integer:
        if not (isinstance(x, int) or (math.isfinite(x) and float(x).is_integer())):
            raise ConfigError(where, f"{name} must be an integer, got {show(x)}")
        x = int(x)
    else:
        x = float(x)
    if isinstance(x, float) and math.isnan(x):
        if nan_ok:
            return x
        raise ConfigError(where, f"{name} must be a number, got nan")
    if domain is not None and not _in_domain(x, domain):
        raise ConfigError(where, f"{name} = {show(x)} is outside its range {domain}")
    return x


def coerce(
    name: str,
    default: Any,
    value: Any,
    where: str,
    *,
    choices: tuple[str, ...] | None = None,
    domain: str | None = None,
    length: int | None = None,
) -> Any:
    """`value` checked against the type of `default` (bool, integer, number, string or list of
    numbers or strings), its `choices` (strings, or each string of a list), its numeric
    `domain` (each number of a list) and a list's `length`; raise ConfigError naming `where`
    and `name`. Integers accept integral numbers (3.0); NaN is accepted only where the
    default is NaN. The configuration table and the simulator's parameters share it."""
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(where, f"{name} must be true or false, got {show(value)}")
        return value
    if isinstance(default, int | float):
        nan_ok = isinstance(default, float) and math.isnan(default)
        return _number(name, value, where, isinstance(default, int), nan_ok, domain)
    if isinstance(default, str):
        if domain == DATE and isinstance(value, dt.date):
            value = value.isoformat()  # TOML's own date (date = 2014-08-15, unquoted)
        if not isinstance(value, str):
            raise ConfigError(where, f"{name} must be a string, got {show(value)}")
        if choices is not None and value not in choices:
            raise ConfigError(where, f"{name} = {value!r} is not one of {', '.join(choices)}")
        if domain == DATE and value:
            parse_date(value, f"{where}: {name}")
        return value
    if isinstance(default, list):
        if isinstance(value, str):
            raise ConfigError(
                where, f'{name} must be a TOML list, e.g. [0.3, 0.5] or ["a", "b"] (strings quoted)'
            )
        if not isinstance(value, list):
            raise ConfigError(where, f"{name} must be a list, got {show(value)}")
        if length is not None and len(value) != length:
            raise ConfigError(where, f"{name} needs {length} values, got {len(value)}")
        if not default or isinstance(default[0], str):  # an empty default lists strings
            if not all(isinstance(x, str) for x in value):
                raise ConfigError(where, f"{name} must be a list of strings")
            unknown = [x for x in value if choices is not None and x not in choices]
            if unknown:
                known = ", ".join(choices or ())
                raise ConfigError(where, f"{name}: unknown {unknown[0]!r} (known: {known})")
            return list(value)
        if not all(isinstance(x, int | float) and not isinstance(x, bool) for x in value):
            raise ConfigError(where, f"{name} must be a list of numbers, got {show(value)}")
        return [_number(name, x, where, False, False, domain) for x in value]
    raise AssertionError(f"default of {name} has unsupported type")


def _coerce_key(section: str, key: str, value: Any, where: str) -> Any:
    spec = SCHEMA[section][1][key]
    d = spec.default
    length = len(d) if isinstance(d, list) and d and not isinstance(d[0], str) else None
    return coerce(
        f"{section}.{key}", d, value, where, choices=spec.choices, domain=spec.domain, length=length
    )


class _Names(Mapping[str, Any]):
    """A read-only mapping whose misspelt names raise at once, by item or by attribute."""

    __slots__ = ("_items", "_kind")

    def __init__(self, items: Mapping[str, Any], kind: str) -> None:
        self._items = items
        self._kind = kind  # how a missing name is named: "key speed.{}", "section [{}]"

    def __getitem__(self, name: str) -> Any:
        try:
            v = self._items[name]
        except KeyError:
            known = ", ".join(self._items)
            raise KeyError(f"unknown {self._kind.format(name)} (known: {known})") from None
        return list(v) if isinstance(v, list) else v

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_"):
            raise AttributeError(name)
        try:
            return self[name]
        except KeyError as e:
            raise AttributeError(e.args[0]) from None

    def __iter__(self) -> Iterator[str]:
        return iter(self._items)

    def __len__(self) -> int:
        return len(self._items)


class Section(_Names):
    """One read-only section of a `Config`: `section["key"]` or `section.key`."""

    __slots__ = ()

    def __init__(self, name: str, values: Mapping[str, Any]) -> None:
        super().__init__(values, f"key {name}.{{}}")

    def __repr__(self) -> str:
        return f"Section({dict(self._items)!r})"


Fragment = Mapping[str, Mapping[str, Any]]


class Config(_Names):
    """A resolved configuration: every key of `SCHEMA` with its checked value, read-only.

    `explicit` holds the keys set above the defaults (by meta.toml, a file, a fragment or
    `--set`), as a fragment that can be layered over another configuration; `set_by` says
    where each of them was set, for the messages that refuse a key's value."""

    __slots__ = ("_values", "_explicit", "_set_by")

    def __init__(
        self,
        values: Mapping[str, Mapping[str, Any]],
        explicit: Fragment | None = None,
        set_by: Mapping[str, str] | None = None,
    ) -> None:
        self._values = {s: dict(body) for s, body in values.items()}
        self._explicit = {s: dict(body) for s, body in (explicit or {}).items() if body}
        self._set_by = dict(set_by or {})
        super().__init__({s: Section(s, body) for s, body in self._values.items()}, "section [{}]")

    @classmethod
    def defaults(cls) -> Config:
        return cls(
            {s: {k: _fresh(v.default) for k, v in keys.items()} for s, (_, keys) in SCHEMA.items()}
        )

    def __eq__(self, other: object) -> bool:
        if isinstance(other, Config):
            return self._values == other._values
        return NotImplemented

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return f"Config(explicit={self._explicit!r})"

    @property
    def explicit(self) -> dict[str, dict[str, Any]]:
        """The keys set above the defaults, as a configuration fragment (a copy)."""
        return {s: {k: _fresh(v) for k, v in body.items()} for s, body in self._explicit.items()}

    def set_by(self, key: str) -> str | None:
        """Where `key` ("section.key") was last set: a file, `--set KEY=VALUE`, a log's
        meta.toml; None at its default."""
        return self._set_by.get(key)

    def error(
        self, key: str, message: str, default: str = "the default configuration"
    ) -> ConfigError:
        """A ConfigError refusing `key`'s value, naming where it was set (`default` when
        nothing set it: the log whose data it does not fit)."""
        return key_error(self, key, message, default)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """Every value as a plain nested dict (a copy)."""
        return {s: {k: _fresh(v) for k, v in body.items()} for s, body in self._values.items()}

    def replace(
        self,
        fragment: Mapping[str, Any] | None = None,
        *,
        sets: Iterable[str] = (),
        where: str | None = None,
    ) -> Config:
        """A copy with `fragment` (checked like a config file, `where` naming it; None: the
        program's own choice, which keeps where a key was set) and then `sets` applied."""
        values, explicit, set_by = self.to_dict(), self.explicit, dict(self._set_by)
        if fragment:
            _merge(values, explicit, fragment, where or "override", set_by if where else None)
        for s in sets:
            _merge(values, explicit, parse_set(s), f"--set {s}", set_by)
        return Config(values, explicit, set_by)


def source_of(cfg: Mapping[str, Any], key: str, default: str = "the default configuration") -> str:
    """`Config.set_by` for any settings (a plain mapping knows no sources), else `default`."""
    return (cfg.set_by(key) if isinstance(cfg, Config) else None) or default


def key_error(
    cfg: Mapping[str, Any], key: str, message: str, default: str = "the default configuration"
) -> ConfigError:
    """`Config.error` for any settings: a plain mapping knows no sources (`default`)."""
    return ConfigError(source_of(cfg, key, default), message, key=key)


def named(cfg: Mapping[str, Any], key: str) -> str:
    """`key = value`, and where it was set (`(--set flow.kind=metric)`), for a message whose
    source is the file the key does not fit."""
    section, name = key.split(".", 1)
    where = source_of(cfg, key, "")
    return f"{key} = {show(cfg[section][name])}" + (f" ({where})" if where else "")


def _fresh(v: Any) -> Any:
    return list(v) if isinstance(v, list) else v


def _merge(
    values: dict[str, dict[str, Any]],
    explicit: dict[str, dict[str, Any]],
    fragment: Mapping[str, Any],
    where: str,
    set_by: dict[str, str] | None = None,
) -> None:
    """Apply a fragment in place, rejecting unknown sections and keys and values outside their
    domain, and recording in `set_by` that `where` set each key; old key names (`RENAMED`)
    are taken under their new ones."""
    if not isinstance(fragment, Mapping):
        raise ConfigError(where, "a configuration must be a table of sections")
    for section, body in fragment.items():
        if not isinstance(body, Mapping):
            raise ConfigError(
                where,
                f"[{section}] must be a table (got {show(body)}); write "
                f"[{section}] on a line of its own with its keys below, or {section}.key = value",
            )
        for key, value in body.items():
            section_now, key_now = RENAMED.get((section, key), (section, key))
            if section_now not in SCHEMA:
                raise ConfigError(
                    where, f"unknown section [{section}] (known: {', '.join(SCHEMA)})"
                )
            if key_now not in SCHEMA[section_now][1]:
                known = ", ".join(SCHEMA[section_now][1])
                raise ConfigError(where, f"unknown key {section}.{key} (known: {known})")
            v = _coerce_key(section_now, key_now, value, where)
            values[section_now][key_now] = v
            explicit.setdefault(section_now, {})[key_now] = v
            if set_by is not None:
                set_by[f"{section_now}.{key_now}"] = where


def parse_set(item: str) -> dict[str, dict[str, Any]]:
    """`section.key=value` (value in TOML syntax; a bare word is taken as a string)."""
    lhs, sep, rhs = item.partition("=")
    section, dot, key = lhs.strip().partition(".")
    if not sep or not dot or not section or not key:
        raise ConfigError(f"--set {item!r}", "expected section.key=value (no spaces around '=')")
    return {section: {key: parse_value(rhs)}}


def parse_value(text: str) -> Any:
    """A value written on the command line: TOML syntax (numbers, true, [lists], "strings"),
    or a bare word taken as a string."""
    text = text.strip()
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text
    except (ValueError, RecursionError) as e:
        raise ConfigError(f"--set value {cut(text)}", toml_limit(e)) from None


ConfigLayer = Config | Mapping[str, Any] | str | Path


def build_config(
    meta: Mapping[str, Any] | None = None,
    files: Iterable[ConfigLayer] = (),
    sets: Iterable[str] = (),
    meta_source: str = "meta.toml",
) -> Config:
    """Defaults, then the log's meta, then each layer of `files` (a TOML file's path, a
    fragment, or a `Config`, of which only its explicit keys count), then --set overrides."""
    values = Config.defaults().to_dict()
    explicit: dict[str, dict[str, Any]] = {}
    set_by: dict[str, str] = {}
    if meta:
        _merge(values, explicit, meta, meta_source, set_by)
    for layer in files:
        if isinstance(layer, Config):
            _merge(values, explicit, layer.explicit, "configuration")
            for name in (f"{s}.{k}" for s, body in layer.explicit.items() for k in body):
                set_by.pop(name, None)
            set_by.update(layer._set_by)
        elif isinstance(layer, Mapping):
            _merge(values, explicit, layer, "configuration", set_by)
        else:
            _merge(values, explicit, read_toml(layer), str(layer), set_by)
    for s in sets:
        _merge(values, explicit, parse_set(s), f"--set {s}", set_by)
    return Config(values, explicit, set_by)


def _meta_source(source: str) -> str:
    """Where a log's own settings come from: a log directory's meta.toml, or a recording's
    reader (a ULog, a bag: the platform it recognised, an EKF parameter), which has none."""
    if Path(source).is_dir():
        return f"{source}/meta.toml"
    return f"{source} (the settings its reader took from it)"


def for_log(
    log: Log,
    config: ConfigLayer | Sequence[ConfigLayer] | None = None,
    sets: Iterable[str] = (),
) -> Config:
    """The configuration a run of `log` uses, exactly as the command line builds it: the
    defaults, the log's own settings (`log.meta`), then `config` (a `Config`, of which only
    the keys set above its defaults count; a fragment; a TOML file's path; or a sequence of
    them), then `sets` (`section.key=value`). An unknown site latitude and longitude come
    from the log's geodetic reference (its first fix). The online calibration's height grid
    grows to cover the log's flow heights (`online_grid`) unless `online.height_max_m` is
    set."""
    if config is None:
        layers: list[ConfigLayer] = []
    elif isinstance(config, Config | Mapping | str | Path):
        layers = [config]
    else:
        layers = list(config)
    cfg = build_config(log.meta, layers, sets, meta_source=_meta_source(log.source))
    ref = log.reference
    if ref is not None and ref.geodetic_origin:
        cfg = site_at_fix(cfg, ref.geodetic_origin, log.source)
    return online_grid(cfg, float(log.flow.height.max(initial=0.0)), log.source)


def site_at_fix(cfg: Config, fix: Sequence[float], where: str) -> Config:
    """`cfg` with an unknown site latitude and longitude from a geodetic fix (lat deg, lon
    deg, ...: a reference's first), `where` naming where it came from."""
    site = cfg["site"]
    fill = {
        key: float(value)
        for key, value in (("latitude_deg", fix[0]), ("longitude_deg", fix[1]))
        if math.isnan(site[key])
    }
    return cfg.replace({"site": fill}, where=where) if fill else cfg


def needs_whole_log(cfg: Config) -> str | None:
    """What in `cfg` needs the whole log before the run, so that `batch.run_chunks` cannot take it
    (`speed.scale = 'batch'`, `reference.use_attitude = True`, `initial.time_s`: the key
    first), else None."""
    if cfg["speed"]["scale"] == "batch":
        return "speed.scale = 'batch'"
    if cfg["reference"]["use_attitude"]:
        return "reference.use_attitude = True"
    if math.isfinite(cfg["initial"]["time_s"]):
        return "initial.time_s"
    return None


def online_grid(cfg: Config, height_max: float, where: str) -> Config:
    """`cfg` with the online calibration's height grid grown to cover `height_max` (m, the
    highest flow height of the log): `online.height_max_m` doubled until it does, and
    `online.bandwidth_m` with it (the kernel stays as many bins wide), each unless set. A
    stream of unknown heights (live) keeps the grid, whose top bin takes every height above
    it."""
    on, explicit = cfg["online"], cfg.explicit.get("online", {})
    if "height_max_m" in explicit or not height_max > on["height_max_m"]:
        return cfg
    grow = 2.0 ** math.ceil(math.log2(height_max / on["height_max_m"]))
    fragment = {"height_max_m": on["height_max_m"] * grow}
    if "bandwidth_m" not in explicit:
        fragment["bandwidth_m"] = on["bandwidth_m"] * grow
    return cfg.replace({"online": fragment}, where=where)


def default_config() -> Config:
    """Every key at its default."""
    return Config.defaults()


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "-inf" if v < 0 else "inf"
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return str(v)


def render_toml(cfg: Mapping[str, Mapping[str, Any]] | None = None) -> str:
    """The configuration as TOML with a comment per key (defaults when `cfg` is None)."""
    cfg = cfg if cfg is not None else default_config()
    out: list[str] = []
    for section, (doc, keys) in SCHEMA.items():
        out.append(f"# {doc}")
        out.append(f"[{section}]")
        for key, spec in keys.items():
            choices = f" [{' | '.join(spec.choices)}]" if spec.choices else ""
            domain = f" (range {spec.domain})" if spec.domain not in (None, DATE) else ""
            out.append(f"# {spec.doc}{choices}{domain}")
            out.append(f"{key} = {_toml_value(cfg[section][key])}")
        out.append("")
    return "\n".join(out)
