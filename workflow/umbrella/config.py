"""Config loading, validation and expansion of sweeps into run keys.

One place for the config contract: the schema file
``workflow/schemas/config.schema.yaml`` holds every key, type, range and
default; :func:`validate` fills the defaults (recursively), checks the
schema and the cross-references the schema cannot express (sweeps naming
scenes, figures naming sweeps, ordered intervals), and raises
:class:`ConfigError` whose message names the offending key.

Float wildcards are formatted once by :func:`fmt` so a value has exactly one
spelling in paths (``0.95``, never ``0.9500000000000001``).
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
from pathlib import Path

SCHEMA_PATH = Path(__file__).resolve().parents[1] / "schemas" / "config.schema.yaml"
NUMBER_RE = r"[0-9]+(\.[0-9]+)?"


class ConfigError(ValueError):
    """Invalid configuration; the message names the key and the accepted values."""


def load_yaml(path):
    """``yaml.safe_load`` of a file (never a full loader)."""
    import yaml

    with open(path) as fh:
        return yaml.safe_load(fh)


def schema():
    return load_yaml(SCHEMA_PATH)


def _resolve(node, root):
    while isinstance(node, dict) and "$ref" in node and len(node) <= 2:
        ref = node["$ref"]
        target = root
        for part in ref.lstrip("#/").split("/"):
            target = target[part]
        extra = {k: v for k, v in node.items() if k != "$ref"}
        node = {**target, **extra}
    return node


def fill_defaults(data, node, root):
    """Recursively insert schema defaults into ``data`` (dicts only)."""
    node = _resolve(node, root)
    if not isinstance(data, dict) or not isinstance(node, dict):
        return data
    for key, sub in node.get("properties", {}).items():
        sub = _resolve(sub, root)
        if key not in data and "default" in sub:
            data[key] = copy.deepcopy(sub["default"])
        if key in data:
            fill_defaults(data[key], sub, root)
    add = node.get("additionalProperties")
    if isinstance(add, dict):
        for key in data:
            if key not in node.get("properties", {}):
                fill_defaults(data[key], add, root)
    return data


def _path(parts):
    out = ""
    for p in parts:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out or "(top level)"


def _describe(err):
    """One readable line for a jsonschema error, naming the key."""
    where = _path(list(err.absolute_path))
    v = err.validator
    if v == "additionalProperties":
        allowed = sorted(err.schema.get("properties", {}))
        extra = sorted(set(err.instance) - set(allowed)) if isinstance(err.instance, dict) else []
        key = f"{where}.{extra[0]}" if extra and where != "(top level)" else (extra[0] if extra else where)
        return f"unknown key {key!r}; accepted keys here: {', '.join(allowed) or '(none)'}"
    if v == "enum":
        return f"{where}: {err.instance!r} is not accepted; accepted values: {', '.join(map(str, err.validator_value))}"
    if v == "pattern":  # only names are constrained by patterns (scene names: directories)
        return (f"{where}: name {err.instance!r} is not accepted; accepted values: names of "
                f"letters, digits and _ (pattern {err.validator_value})")
    if v == "oneOf":
        enums = [s.get("enum") or (s.get("items") or {}).get("enum") for s in err.validator_value]
        enums = [e for e in enums if e]
        acc = f"; accepted values: {', '.join(map(str, enums[0]))}" if enums else ""
        return f"{where}: {err.instance!r} is not valid{acc}"
    return f"{where}: {err.message}"


def _check_finite(node, parts=()):
    """Refuse NaN and infinities anywhere (YAML reads ``.nan`` / ``.inf`` as floats,
    and they pass every ``minimum`` / ``maximum`` of the schema)."""
    if isinstance(node, dict):
        for k, v in node.items():
            _check_finite(v, parts + (k,))
    elif isinstance(node, (list, tuple)):
        for i, v in enumerate(node):
            _check_finite(v, parts + (i,))
    elif isinstance(node, float) and not math.isfinite(node):
        raise ConfigError(f"{_path(list(parts))}: {node!r} is not accepted; accepted values: "
                          "finite numbers")


def _validator_class():
    """Draft 2020-12 with a strict ``integer``: 2000.0 is refused (it would reach
    ``range()`` and numpy sizes as a float), booleans too."""
    import jsonschema

    base = jsonschema.Draft202012Validator
    checker = base.TYPE_CHECKER.redefine(
        "integer", lambda _c, x: isinstance(x, int) and not isinstance(x, bool))
    return jsonschema.validators.extend(base, type_checker=checker)


def _check_path_spelling(cfg):
    """Every swept number must survive its path spelling (:func:`fmt`): a job reads its
    parameters back from the file name, so 1e-12 (spelled '0') or 1e12 would run
    another value or match no rule."""
    for name, sw in cfg["sweeps"].items():
        for key in ("angle", "p", "lambda0", "lambdaR"):
            for i, v in enumerate(sw[key]):
                try:
                    s = fmt(v)
                    ok = abs(float(s) - v) <= 1e-6 * abs(v)
                    why = f"it would read back as {s}"
                except ConfigError:
                    ok, why = False, "it has no plain decimal spelling"
                if not ok:
                    raise ConfigError(
                        f"sweeps.{name}.{key}[{i}]: {v!r} cannot be spelled in a file name "
                        f"({why}); accepted values: numbers from 1e-4 to 1e10 with at most "
                        "9 decimals")


def _check_outline(geometry):
    """Read and fit the outline CSV now, so a bad file stops the study before any job."""
    import csv

    path = geometry["outline"]
    if path is None:
        return
    if not Path(path).is_file():
        raise ConfigError(f"geometry.outline: file {path!r} not found; accepted values: null "
                          "(built-in Clytia outline) or a CSV file with columns surface "
                          "(outer|inner), r, z")
    from .geometry import profiles

    try:
        profiles(geometry)
    except (ValueError, OSError, csv.Error) as err:
        raise ConfigError(f"geometry.outline: {err}; accepted values: null or a CSV file with "
                          "columns surface (outer|inner), r, z and enough points per surface "
                          f"for a degree-{geometry['degree']} fit") from None


def validate(cfg):
    """Fill defaults and validate a config dict in place; return it.

    Raises ConfigError naming the first offending key.
    """
    import jsonschema

    if not isinstance(cfg, dict):
        raise ConfigError("config must be a mapping")
    _check_finite(cfg)
    root = schema()
    fill_defaults(cfg, root, root)
    validator = _validator_class()(root)
    errors = sorted(validator.iter_errors(cfg), key=lambda e: (len(list(e.absolute_path)), str(e.absolute_path)))
    if errors:
        # deepest-first is most specific for oneOf/anyOf
        best = jsonschema.exceptions.best_match(errors)
        raise ConfigError(_describe(best))
    cfg["scenes"].setdefault("baseline", {})
    fill_defaults(cfg, root, root)
    for name, sw in cfg["sweeps"].items():
        if sw["scene"] not in cfg["scenes"]:
            raise ConfigError(f"sweeps.{name}.scene: unknown scene {sw['scene']!r}; "
                              f"accepted values: {', '.join(sorted(cfg['scenes']))}")
    for fig, sw in cfg["figures"].items():
        if fig in ("marked", "example") or sw is None:
            continue
        if sw not in cfg["sweeps"]:
            raise ConfigError(f"figures.{fig}: unknown sweep {sw!r}; "
                              f"accepted values: {', '.join(sorted(cfg['sweeps']))}")
    for key in ("tip_z", "tip_z_wide", "proper_band"):
        a, b = cfg["metrics"][key]
        if not a < b:
            raise ConfigError(f"metrics.{key}: need a < b, got [{a}, {b}]")
    for key in ("tip_z", "tip_z_wide"):
        a, b = cfg["metrics"][key]
        if not 0 <= a < b <= 1:
            raise ConfigError(f"metrics.{key}: fractions of z_max must lie in [0, 1], got [{a}, {b}]")
    _check_path_spelling(cfg)
    _check_outline(cfg["geometry"])
    # a scene carries only the settings of the effects it uses, so that a
    # default of an unused effect is not a parameter of its runs (changing
    # the contact defaults must not rerun the baseline)
    for scene in cfg["scenes"].values():
        for effect in ("contact", "pin", "trajectory"):
            if effect not in scene["effects"]:
                scene.pop(effect, None)
    return cfg


def load(configfile=None, given=None):
    """The study's config: ``given`` (Snakemake's) or the shipped file, validated.

    Snakemake merges ``--configfile`` into ``configfile:`` key by key, so the
    Snakefile declares none: when the user gave a config with ``sweeps`` it is
    used alone; otherwise the shipped ``configfile`` is read and the given
    keys (``--config``) are laid over it.
    """
    given = copy.deepcopy(dict(given or {}))
    if "sweeps" in given:
        cfg = given
    else:
        cfg = load_yaml(configfile) if configfile else {}
        _deep_update(cfg, given)
    return validate(cfg)


def _deep_update(base, extra):
    for k, v in extra.items():
        if isinstance(v, dict) and isinstance(base.get(k), dict):
            _deep_update(base[k], v)
        else:
            base[k] = v


def fmt(x) -> str:
    """The single spelling of a number in paths: ``%g`` of the value rounded to 9 digits."""
    v = round(float(x), 9)
    s = f"{v:.10g}"
    if "e" in s:
        raise ConfigError(f"value {x!r} is too small or large for a path")
    return s


def sweep_cuts(sw):
    return [sw["cut"]] if isinstance(sw["cut"], str) else list(sw["cut"])


def runs_of_sweep(sw):
    """Run keys (dicts of formatted strings) of one sweep."""
    out = []
    for cut, angle, i, p, l0, lR in itertools.product(sweep_cuts(sw), sw["angle"], range(sw["meshes"]),
                                                     sw["p"], sw["lambda0"], sw["lambdaR"]):
        angle_s = "0" if cut == "none" else fmt(angle)
        out.append(dict(scene=sw["scene"], cut=cut, angle=angle_s, mesh=str(i),
                        lambda0=fmt(l0), lambdaR=fmt(lR), p=fmt(p)))
    return out


def all_runs(cfg):
    """Unique run keys of all sweeps, in a stable order (shared points run once)."""
    seen, out = set(), []
    for sw in cfg["sweeps"].values():
        for r in runs_of_sweep(sw):
            key = tuple(r.values())
            if key not in seen:
                seen.add(key)
                out.append(r)
    return out


def all_meshes(cfg):
    """Unique (cut, angle, mesh index) of all sweeps."""
    return sorted({(r["cut"], r["angle"], r["mesh"]) for r in all_runs(cfg)},
                  key=lambda t: (t[0], float(t[1]), int(t[2])))


def max_replicates(cfg):
    return max(sw["meshes"] for sw in cfg["sweeps"].values())


def run_hash(cfg, scene):
    """Hash of every config value a run depends on (not the sweeps themselves)."""
    part = {k: cfg[k] for k in ("geometry", "mesh", "relax", "metrics")}
    part["scene"] = cfg["scenes"][scene]
    return hashlib.sha256(json.dumps(part, sort_keys=True).encode()).hexdigest()[:12]


def run_stem(r):
    """Path stem of a run below results/runs/."""
    return (f"{r['scene']}/{r['cut']}_{r['angle']}/mesh{r['mesh']}/"
            f"l0_{r['lambda0']}_lR_{r['lambdaR']}_p_{r['p']}")
