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

SCHEMA_PATH = Path(__file__).resolve().parents[2] / "schemas" / "config.schema.yaml"
NUMBER_RE = r"[0-9]+(\.[0-9]+)?"


class ConfigError(ValueError):
    """Invalid configuration; the message names the key and the accepted values."""


# Limits of what a config may be (a config of the paper's study has ~400 values).
MAX_VALUES = 100_000      # values once YAML aliases are expanded (an alias bomb expands to ~10^9)
MAX_DEPTH = 32            # nesting levels
NAME_MAX_BYTES = 255      # a file name component (ext4, xfs, apfs, ntfs)
# the longest file name built from a name: scenes are directories themselves
# (results/runs/SCENE/...); sweeps become results/figures/scenes/SWEEP_KIND.EXT
_NAME_SUFFIX = {"scenes": "", "sweeps": "_trajectory.png"}


def _duplicate_keys(node, parts=(), seen=None):
    """Refuse a key given twice in one mapping of a composed YAML document (PyYAML
    keeps the last one silently).  Each node is visited once, so aliases cost
    nothing here; merge keys (``<<: *base``) may still be overridden."""
    import yaml

    seen = set() if seen is None else seen
    if id(node) in seen:
        return
    seen.add(id(node))
    if isinstance(node, yaml.MappingNode):
        first = {}
        for key, value in node.value:
            if key.tag == "tag:yaml.org,2002:merge":
                continue
            name = key.value if isinstance(key, yaml.ScalarNode) else str(key.start_mark)
            if isinstance(key, yaml.ScalarNode):
                prev = first.setdefault((key.tag, key.value), key)
                if prev is not key:
                    raise ConfigError(
                        f"{_path(list(parts + (name,)))}: key {name!r} is given twice (lines "
                        f"{prev.start_mark.line + 1} and {key.start_mark.line + 1}); YAML would "
                        "silently keep only the last; accepted: each key once")
            _duplicate_keys(value, parts + (name,), seen)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            _duplicate_keys(item, parts + (i,), seen)


def _json_pairs(pairs):
    out = {}
    for k, v in pairs:
        if k in out:
            raise ConfigError(f"key {k!r} is given twice in one object; JSON readers keep only "
                              "the last; accepted: each key once")
        out[k] = v
    return out


def load_yaml(path, fast=False):
    """Safe YAML (or JSON) of a file (never a full loader), refusing duplicate keys and
    configs with more than MAX_VALUES values or MAX_DEPTH levels once aliases are
    expanded.  Raises ConfigError naming the file (and the lines of a duplicate key).
    ``fast``: compose with libyaml's safe loader where PyYAML has it (10x faster;
    for the workflow's own schema, not for user configs)."""
    text = Path(path).read_text(encoding="utf-8")
    try:
        data = _parse(text, fast)
        check_size(data)
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from None
    return data


def _parse(text, fast=False):
    """JSON first, then YAML, as Snakemake reads a config file."""
    import yaml

    try:
        return json.loads(text, object_pairs_hook=_json_pairs)
    except json.JSONDecodeError:
        pass
    loader = (getattr(yaml, "CSafeLoader", yaml.SafeLoader) if fast else yaml.SafeLoader)(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _duplicate_keys(node)
        return loader.construct_document(node)
    except yaml.YAMLError as err:
        raise ConfigError(f"not valid YAML: {err}") from None
    finally:
        loader.dispose()


def check_size(data):
    """Refuse a config that is too big or deep to walk: YAML aliases share one object,
    so a 600-byte file can stand for 10^9 values, and every walk of the loaded
    object (validation, hashing) is exponential in the alias depth.  The walk here
    stops after MAX_VALUES values."""
    count = 0
    stack = [(data, ())]
    while stack:
        node, parts = stack.pop()
        count += 1
        if count > MAX_VALUES:
            raise ConfigError(f"{_path(list(parts))}: the config has more than {MAX_VALUES} values "
                              "(YAML aliases counted as often as they are used); accepted: at most "
                              f"{MAX_VALUES} values (an alias nested in aliases multiplies them)")
        if len(parts) > MAX_DEPTH:
            raise ConfigError(f"{_path(list(parts[:MAX_DEPTH]))}...: nested deeper than {MAX_DEPTH} "
                              f"levels; accepted: at most {MAX_DEPTH}")
        if isinstance(node, dict):
            stack.extend((v, parts + (k,)) for k, v in node.items())
        elif isinstance(node, (list, tuple)):
            stack.extend((v, parts + (i,)) for i, v in enumerate(node))


_FLOAT_RE = None


def coerce_cli(value):
    """Types of ``--config`` values: Snakemake parses a nested value such as
    ``export='{ply: true}'`` with YAML's BaseLoader, so every leaf arrives as a
    string ('true', '1.0e-6', '400').  Each string is read again with
    ``yaml.safe_load`` (and one like '1e-6', a number in YAML 1.2 that PyYAML
    reads as a string, becomes a float); the result is validated as any config."""
    import re

    import yaml

    global _FLOAT_RE
    if _FLOAT_RE is None:
        _FLOAT_RE = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?")
    if isinstance(value, dict) or hasattr(value, "items"):
        return {k: coerce_cli(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [coerce_cli(v) for v in value]
    if not isinstance(value, str):
        return value
    try:
        out = yaml.safe_load(value)
    except yaml.YAMLError:
        return value
    if isinstance(out, str) and _FLOAT_RE.fullmatch(out.strip()):
        return float(out)
    return out if isinstance(out, (bool, int, float, str)) or out is None else value


_SCHEMA = None


def schema():
    """The config schema, parsed once per process (validate() and the benchmark
    settings each ask for it while the Snakefile is read); a copy each call.  The
    ``relax`` section's solver options come from their one declaration,
    :func:`umbrella.solve.options.schema_properties`."""
    global _SCHEMA
    if _SCHEMA is None:
        from umbrella.solve.options import schema_properties

        _SCHEMA = load_yaml(SCHEMA_PATH, fast=True)
        _SCHEMA["properties"]["relax"]["properties"].update(schema_properties())
    return copy.deepcopy(_SCHEMA)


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
    if v == "pattern":  # only names are constrained by patterns (scene and sweep names: file names)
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


def _full_pattern(validator, pattern, instance, schema):
    """``pattern`` as JSON Schema (ECMA-262) means it: a final ``$`` is the end of the
    string.  Python's ``re.search`` lets ``$`` match before a trailing newline, which let
    the sweep name 'a\\n' through; here a final ``$`` is ``\\Z``."""
    import re

    import jsonschema

    if not validator.is_type(instance, "string"):
        return
    rx = pattern[:-1] + r"\Z" if pattern.endswith("$") and not pattern.endswith(r"\$") else pattern
    if not re.search(rx, instance):
        yield jsonschema.ValidationError(f"{instance!r} does not match {pattern!r}")


def _validator_class():
    """Draft 2020-12 with a strict ``integer``: 2000.0 is refused (it would reach
    ``range()`` and numpy sizes as a float), booleans too; ``pattern`` anchored as
    ECMA-262 anchors it (:func:`_full_pattern`)."""
    import jsonschema

    base = jsonschema.Draft202012Validator
    checker = base.TYPE_CHECKER.redefine(
        "integer", lambda _c, x: isinstance(x, int) and not isinstance(x, bool))
    return jsonschema.validators.extend(base, validators={"pattern": _full_pattern},
                                        type_checker=checker)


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


def _short(name):
    return repr(name) if len(name) <= 40 else f"{name[:30]!r}... ({len(name)} characters)"


def _check_names(cfg):
    """Scene and sweep names become file names: at most NAME_MAX_BYTES bytes per component."""
    for section, suffix in _NAME_SUFFIX.items():
        limit = NAME_MAX_BYTES - len(suffix)
        for name in cfg[section]:
            if len(name.encode()) > limit:
                where = (f"results/runs/{{NAME}}/" if section == "scenes"
                         else f"results/figures/scenes/{{NAME}}{suffix}")
                raise ConfigError(f"{section}: name {_short(name)} is too long; accepted values: "
                                  f"names of at most {limit} bytes (it becomes the file name "
                                  f"{where}, and a file name has at most {NAME_MAX_BYTES} bytes)")


SWEPT = ("angle", "p", "lambda0", "lambdaR")


def _dedup_sweep_values(cfg, notes):
    """One run per spelling: a value listed twice in a sweep is one run (the
    duplicate is dropped, so fits and means count it once); two different values
    with the same path spelling (0.825 and 0.8250000001) would silently be one
    run too and are refused, within a sweep and across sweeps."""
    spelled = {}
    for name, sw in cfg["sweeps"].items():
        for key in SWEPT:
            kept = []
            for i, v in enumerate(sw[key]):
                s = fmt(v)
                other = spelled.setdefault((key, s), (name, i, v))
                if float(other[2]) != float(v):
                    raise ConfigError(
                        f"sweeps.{name}.{key}[{i}]: {v!r} and sweeps.{other[0]}.{key}[{other[1]}] = "
                        f"{other[2]!r} are both spelled {s} in file names, so they would be one run; "
                        "accepted values: numbers that differ within 9 decimals (give one of them)")
                if any(float(k) == float(v) for k in kept):
                    notes.append(f"sweeps.{name}.{key}: {v!r} is listed twice; it is one run")
                    continue
                kept.append(v)
            sw[key] = kept


# what a run costs Snakemake in a dry run (docs/performance.md: 40,000 runs took 116 s, 820 MB)
DRY_RUN_S_PER_RUN = 3e-3
DRY_RUN_MB_PER_RUN = 0.02


def sweep_size(sw):
    """Runs of one sweep's grid (an uncut sweep has one angle), before shared points are merged."""
    cuts = sweep_cuts(sw)
    angles = sum(1 if c == "none" else len(sw["angle"]) for c in cuts)
    return angles * sw["meshes"] * len(sw["p"]) * len(sw["lambda0"]) * len(sw["lambdaR"])


def _sweep_keys(sw):
    """Run keys of one sweep as tuples, one at a time (:func:`runs_of_sweep`'s keys)."""
    ps, l0s, lRs = ([fmt(v) for v in sw[k]] for k in ("p", "lambda0", "lambdaR"))
    for cut in sweep_cuts(sw):
        for angle in (["0"] if cut == "none" else [fmt(a) for a in sw["angle"]]):
            for key in itertools.product(range(sw["meshes"]), ps, l0s, lRs):
                yield (sw["scene"], cut, angle) + key


def _check_run_count(cfg):
    """Refuse a study of more than ``max_runs`` relaxations before anything is expanded:
    the grid sizes are products of list lengths; only when their sum passes the cap are
    the shared points counted, one key at a time, stopping one past the cap."""
    cap = cfg["max_runs"]
    sizes = {name: sweep_size(sw) for name, sw in cfg["sweeps"].items()}
    total = sum(sizes.values())
    if total <= cap:
        return
    seen = set()
    for sw in cfg["sweeps"].values():
        for key in _sweep_keys(sw):
            seen.add(key)
            if len(seen) > cap:
                break
        if len(seen) > cap:
            break
    else:
        return
    per = ", ".join(f"{name}: {n:,}" for name, n in sorted(sizes.items(), key=lambda kv: -kv[1])[:5])
    raise ConfigError(
        f"sweeps: the sweeps ask for {total:,} runs ({per}{', ...' if len(sizes) > 5 else ''}; "
        f"more than {cap:,} once shared points are merged); a dry run alone would take Snakemake "
        f"~{total * DRY_RUN_S_PER_RUN / 60:,.0f} min and ~{total * DRY_RUN_MB_PER_RUN / 1024:,.1f} GB; "
        f"accepted: at most max_runs = {cap} runs (shorten the lists, or raise max_runs)")


# the cut each figure section draws (the schema's descriptions): a sweep whose
# first cut is another would draw nothing or crash its panels
FIGURE_CUTS = {"contractile": "linear", "extensile": "linear", "spiral": "spiral",
               "linear15": "linear", "linear45": "linear"}


def _check_figures(cfg):
    """Figure sections name sweeps of the cut they draw; the example run and the
    marked points are points of the contractile sweep (else they would be runs
    that appear in no table)."""
    figs, sweeps = cfg["figures"], cfg["sweeps"]
    for fig, cut in FIGURE_CUTS.items():
        name = figs.get(fig)
        if name and sweep_cuts(sweeps[name])[0] != cut:
            raise ConfigError(f"figures.{fig}: sweep {name!r} has cut {sweeps[name]['cut']!r}; "
                              f"accepted values: sweeps whose (first) cut is {cut}")
    name = figs.get("angles")
    if name:
        cuts = sweep_cuts(sweeps[name])
        if "linear" not in cuts or not set(cuts) <= {"linear", "spiral"}:
            raise ConfigError(f"figures.angles: sweep {name!r} has cut {sweeps[name]['cut']!r}; "
                              "accepted values: sweeps with cut linear or [linear, spiral]")
    name = figs.get("contractile")
    if not name:
        return
    sw = sweeps[name]
    have = {k: {fmt(v) for v in sw[k]} for k in ("lambda0", "lambdaR", "p")}
    grid = (f"lambda0 in {sw['lambda0']}, lambdaR in {sw['lambdaR']}, p in {sw['p']} "
            f"(sweep {name!r}, figures.contractile)")
    if not all(fmt(v) in have[k] for k, v in zip(("lambda0", "lambdaR", "p"), figs["example"])):
        raise ConfigError(f"figures.example: {figs['example']} is not a run of sweep {name!r}; "
                          f"accepted values: [lambda0, lambdaR, p] with {grid}")
    for i, pt in enumerate(figs["marked"]):
        if not all(fmt(v) in have[k] for k, v in zip(("lambda0", "lambdaR"), pt)):
            raise ConfigError(f"figures.marked[{i}]: {pt} is not a point of sweep {name!r}; "
                              f"accepted values: [lambda0, lambdaR] with {grid}")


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
    from umbrella.model.geometry import load_outline, profiles

    try:
        profs = profiles(geometry)      # counts, signs and the fit first
        _check_outline_points(load_outline(path), path)
        _check_enclosure(profs, path)
    except (ValueError, OSError, csv.Error, UnicodeDecodeError) as err:
        raise ConfigError(f"geometry.outline: {err}; accepted values: null or a CSV file with "
                          "columns surface (outer|inner), r, z and enough points per surface "
                          f"for a degree-{geometry['degree']} fit") from None


# how far an outline may miss its own apex and rim (fractions of its widest radius, height)
OUTLINE_TOL = 0.05


def _check_outline_points(pts, path):
    """Each surface is one meridian r(z) from the rim (z ~ 0) to the apex (r ~ 0 at its
    highest point): one point per height.  An outline of the lower half only (its top point
    far from the axis) was fitted as if its top were the apex."""
    import numpy as np

    for s, rz in pts.items():
        arr = np.array(rz, dtype=float).reshape(-1, 2)
        if len(arr) == 0:
            continue                    # fit_profile says how many points it needs
        r, z = arr[:, 0], arr[:, 1]
        where = f"outline {path}, {s} surface"
        uz, first, counts = np.unique(z, return_index=True, return_counts=True)
        if (counts > 1).any():
            dup = uz[counts > 1][0]
            i, j = np.flatnonzero(z == dup)[:2]
            raise ValueError(f"{where}: z = {dup:g} is given twice (its points {i + 1} and {j + 1}, "
                             f"r {r[i]:g} and {r[j]:g}); a meridian has one radius per height")
        if not (np.all(np.isfinite(r)) and np.all(np.isfinite(z))):
            continue                    # fit_profile names it
        top, r_max = int(np.argmax(z)), float(r.max())
        if r[top] > OUTLINE_TOL * r_max:
            raise ValueError(f"{where}: its highest point (z = {z[top]:g}) has r = {r[top]:g}, "
                             f"{r[top] / r_max:.0%} of its widest radius {r_max:g}: the outline does "
                             "not reach the apex (r = 0 at the top; e.g. only its lower half is given)")
        if z.min() > OUTLINE_TOL * z[top]:
            raise ValueError(f"{where}: its lowest point is at z = {z.min():g}, "
                             f"{z.min() / z[top]:.0%} of its height: the outline does not start at "
                             "the rim (z = 0)")


def _check_enclosure(profs, path):
    """The exumbrella (outer) encloses the subumbrella (inner): its apex is higher and its
    radius at least as large at every height of the inner surface (swapped surfaces were
    classed proper instead of under)."""
    import numpy as np

    out, inn = profs["outer"], profs["inner"]
    tol = 1e-3 * max(out.r_max, inn.r_max)
    if inn.z_apex > out.z_apex:
        raise ValueError(f"outline {path}: the inner surface's apex (z = {inn.z_apex:g}) is above the "
                         f"outer one's (z = {out.z_apex:g}); the outer (exumbrella) surface must "
                         "enclose the inner (subumbrella) one -- are the two swapped?")
    z = np.linspace(0.0, inn.z_apex, 2001)
    gap = out.r(z) - inn.r(z)
    k = int(np.argmin(gap))
    if gap[k] < -tol:
        raise ValueError(f"outline {path}: at z = {z[k]:.4g} the inner surface (r = {inn.r(z[k]):.4g}) "
                         f"is outside the outer one (r = {out.r(z[k]):.4g}); the outer (exumbrella) "
                         "surface must enclose the inner (subumbrella) one -- are the two swapped?")


def validate(cfg, notes=None):
    """Fill defaults and validate a config dict in place; return it.

    Raises ConfigError naming the first offending key.  A value given twice in
    one sweep list is dropped (it is one run); ``notes`` (a list) receives one
    line per such change.
    """
    notes = [] if notes is None else notes
    import jsonschema

    if not isinstance(cfg, dict):
        raise ConfigError("config must be a mapping")
    check_size(cfg)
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
    bc = cfg["benchmarks"]["contact"]
    for i, d in enumerate(bc["timed_distances"]):
        if d not in bc["distances"]:   # it would be timed once only, with nothing saying so
            raise ConfigError(f"benchmarks.contact.timed_distances[{i}]: {d!r} is not one of "
                              f"benchmarks.contact.distances {bc['distances']}")
    _check_path_spelling(cfg)
    _check_names(cfg)
    _dedup_sweep_values(cfg, notes)
    _check_run_count(cfg)
    _check_figures(cfg)
    _check_outline(cfg["geometry"])
    # a scene carries only the settings of the effects it uses, so that a
    # default of an unused effect is not a parameter of its runs (changing
    # the contact defaults must not rerun the baseline)
    for scene in cfg["scenes"].values():
        for effect in ("contact", "pin", "trajectory"):
            if effect not in scene["effects"]:
                scene.pop(effect, None)
    return cfg


def load(configfile=None, given=None, files=(), overrides=None, notes=None):
    """The study's config: ``given`` (Snakemake's) or the shipped file, validated.

    Snakemake merges ``--configfile`` into ``configfile:`` key by key, so the
    Snakefile declares none: when the user gave a config with ``sweeps`` it is
    used alone; otherwise the shipped ``configfile`` is read and the given
    keys (``--config``) are laid over it.

    Snakemake has read the ``--configfile`` ``files`` already, keeping the last of
    duplicate keys: they are read again here with :func:`load_yaml` (which refuses
    them).  ``overrides`` are the ``--config`` values; their nested leaves arrive
    as strings and are typed again (:func:`coerce_cli`) over ``given``.
    """
    for f in files:
        load_yaml(f)
    check_size(given or {})
    given = copy.deepcopy(dict(given or {}))
    if overrides:
        _deep_update(given, coerce_cli(dict(overrides)))
    if "sweeps" in given:
        cfg = given
    else:
        cfg = load_yaml(configfile) if configfile else {}
        _deep_update(cfg, given)
    return validate(cfg, notes)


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
    out = {}
    lists = (sweep_cuts(sw), sw["angle"], range(sw["meshes"]), sw["p"], sw["lambda0"], sw["lambdaR"])
    if not all(lists):
        return []
    # each value spelt once (a 4,000-run sweep has ~50 values)
    ps, l0s, lRs = ([fmt(v) for v in sw[k]] for k in ("p", "lambda0", "lambdaR"))
    for cut, angle in itertools.product(lists[0], lists[1]):
        angle_s = "0" if cut == "none" else fmt(angle)   # an uncut mesh has one "angle"
        for i, p, l0, lR in itertools.product(range(sw["meshes"]), ps, l0s, lRs):
            r = dict(scene=sw["scene"], cut=cut, angle=angle_s, mesh=str(i), lambda0=l0, lambdaR=lR, p=p)
            out.setdefault(tuple(r.values()), r)        # each run once
    return list(out.values())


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


def all_meshes(cfg, runs=None):
    """Unique (cut, angle, mesh index) of all sweeps (of ``runs``: :func:`all_runs`, given or not)."""
    runs = all_runs(cfg) if runs is None else runs
    return sorted({(r["cut"], r["angle"], r["mesh"]) for r in runs},
                  key=lambda t: (t[0], float(t[1]), int(t[2])))


def max_replicates(cfg):
    return max(sw["meshes"] for sw in cfg["sweeps"].values())


def run_hash(cfg, scene):
    """Hash of every config value a run depends on (not the sweeps themselves)."""
    part = {k: cfg[k] for k in ("geometry", "mesh", "relax", "metrics")}
    part["scene"] = cfg["scenes"][scene]
    return hashlib.sha256(json.dumps(part, sort_keys=True).encode()).hexdigest()[:12]


def run_stem(r):
    """Path stem of a run below results/runs/ (:func:`umbrella.study.paths.run_stem`, the one template)."""
    from umbrella.study.paths import run_stem as stem

    return stem(r)


def mesh_stem(r):
    """Path stem of a run's cut mesh below results/meshes/ (:data:`umbrella.study.paths.MESH`)."""
    from umbrella.study.paths import MESH

    return MESH.format(**r)


_RUN_PATH_RE = None


def parse_run_path(path):
    """``(root, key)`` of a run file ``ROOT/runs/<run_stem>.<part>.parquet`` (the
    inverse of :func:`run_stem`; key values are the path's strings), or None when
    the path does not follow the template."""
    import re

    from umbrella.study.paths import RUN

    global _RUN_PATH_RE
    if _RUN_PATH_RE is None:
        n = NUMBER_RE
        fields = dict(scene=r"[A-Za-z0-9_]+", cut="linear|spiral|none", angle=n, mesh="[0-9]+",
                      lambda0=n, lambdaR=n, p=n)
        pat = re.escape(RUN)  # the one run template, its wildcards as named groups
        for name, rx in fields.items():
            pat = pat.replace(re.escape("{" + name + "}"), f"(?P<{name}>{rx})", 1)
        _RUN_PATH_RE = re.compile(rf"(?:(?P<root>.*)/)?runs/{pat}\.[a-z]+\.parquet")
    m = _RUN_PATH_RE.fullmatch(str(path).replace("\\", "/"))
    if not m:
        return None
    d = m.groupdict()
    return d.pop("root") or ".", {k: d[k] for k in ("scene", "cut", "angle", "mesh", "lambda0",
                                                    "lambdaR", "p")}
