"""Scenario files: read a TOML scenario, expand its study into cases, check everything.

A scenario names the FMUs of a co-simulation, their parameters, how their
variables are wired, the time grid, the master algorithm and what to record.
A *study* expands one scenario into several cases (for example every
controller × step and sine). The format is summarised in :data:`FORMAT` below
and described in the README's "Scenario files" section; ``scenarios/paper.toml``
(the paper's study) is a commented example.

``load_scenario`` checks the whole file before anything runs and raises
:class:`ScenarioError` carrying *every* problem found, each naming the file,
the key and what is wrong. The tables, keys, value types and ranges are
declared once in :mod:`scenarios.scenario.schema` (also published as JSON
Schema by ``eha schema``); this module checks what needs more than one key
(times on a whole grid, the Gauss–Seidel order, the study's expansion into
cases) and, per case, the FMUs: variable names, causalities and types come
from each FMU's ``modelDescription.xml``; nothing about the project's models
is hard-coded here. A problem inside a study level names the level's key.
"""
from __future__ import annotations

import hashlib
import itertools
import math
import re
import string
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from ..model.case import (ALGORITHMS, METRIC_KINDS, Case, Component, Connection,
                          Experiment, FmuInfo, MetricsSpec, Variable)
from ..model import check
from ..model.archive import archive_file_problem
from ..model.fmu import project_fmu_dir, project_models, read_fmu_info
from ..model.text import (_ONE_LINE, _clip, _finite_number, _is_number, _key, _name, _names, _ref,
                          _show, _typename)
from . import verdicts
from .vocabulary import FIGURE_KINDS, INVALID
from .tomlscan import _toml_problem

__all__ = ["ScenarioError", "Variable", "FmuInfo", "Experiment", "Component", "Connection",
           "MetricsSpec", "Case", "Compare", "Published", "Figure", "Scenario",
           "load_scenario", "read_fmu_info", "project_fmu_dir", "project_models",
           "ALGORITHMS", "FORMAT"]

FORMAT = """\
Top level    name, description, connections = ["comp.var -> comp.var", ...]
[experiment] start, stop, step (communication step), tolerance (passed to fmi2SetupExperiment)
[master]     algorithm = "gauss-seidel" | "jacobi"; order = [component names] (Gauss-Seidel order)
[components.NAME]
             fmu = "EhaPlant" (a project FMU) or "path/to/file.fmu" (relative to the scenario)
             parameters = {name = value}   set before initialisation
             inputs = {name = value}       values of unconnected inputs (held constant)
             record = [output names] or "outputs" (every Real output)
             every = n                     step only every n-th communication point (multi-rate)
[metrics]    kind = "step" | "tracking"; reference = "comp.var"; output = "comp.var";
             window = [t0, t1]; pressures = ["comp.var", ...]; step_time = t
[study]      case_name = "{factor}-{factor}"
[study.factors.FACTOR.LEVEL]  a patch of the keys above (experiment, master, components,
             metrics, connections), merged into the base scenario for that case
[study.compare]   factor, metric, where = {factor = level}, pairs = ["A-B", ...]
[study.published] source, metric, values = {level = value}, eta_pct = {"A-B" = value}
[[study.figures]] file, kind = "response" | "error" | "gains", cases = [...], title,
             variables = [...] (gains), window = [t0, t1]"""


#: the largest number of communication steps a scenario may ask for
MAX_STEPS = 1e9
#: the largest number of cases a study may expand into
MAX_CASES = 10_000
#: the range of an FMI 2 Integer (a C int)
INT_RANGE = (-2**31, 2**31 - 1)

_EXPERIMENT_KEYS = ("start", "stop", "step", "tolerance")

# used with fullmatch: "$" would also match before a final line break
_NAME_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_FILE_NAME_RE = re.compile(r"[A-Za-z0-9_.+-]+")

DEFAULTS = {"start": 0.0, "tolerance": 1e-6, "algorithm": "gauss-seidel"}


class ScenarioError(Exception):
    """A scenario file has problems; ``problems`` lists every one as ``file: key: message``."""

    def __init__(self, problems: list[str]):
        self.problems = list(problems)
        n = len(self.problems)
        head = f"{n} problem{'s' if n != 1 else ''} in the scenario:"
        super().__init__("\n".join([head] + ["  " + p for p in self.problems]))


# ----------------------------------------------------------------------------- records

@dataclass(frozen=True)
class Compare:
    factor: str
    metric: str
    where: dict[str, str]
    pairs: tuple[tuple[str, str], ...]


@dataclass(frozen=True)
class Published:
    source: str
    metric: str
    values: dict[str, float]
    eta_pct: dict[str, float]


@dataclass(frozen=True)
class Figure:
    file: str
    kind: str
    cases: tuple[str, ...]
    title: str = ""
    variables: tuple[str, ...] = ()
    window: tuple[float, float] | None = None


@dataclass(frozen=True)
class Scenario:
    name: str
    path: Path
    sha256: str
    description: str
    cases: list[Case]
    factors: dict[str, list[str]] = field(default_factory=dict)
    compare: Compare | None = None
    published: Published | None = None
    figures: tuple[Figure, ...] = ()

    @property
    def fmus(self) -> dict[str, FmuInfo]:
        """Every FMU used, by model name."""
        out: dict[str, FmuInfo] = {}
        for case in self.cases:
            for comp in case.components.values():
                out.setdefault(comp.fmu.model_name, comp.fmu)
        return out


# ----------------------------------------------------------------------------- helpers

class _Problems:
    """Collects ``file: key: message`` lines, each once, in the order found."""

    def __init__(self, file: Path):
        self.file = file
        self.items: list[str] = []
        self._seen: set[str] = set()

    def add(self, key: str, message: str) -> None:
        text = f"{self.file}: {key.translate(_ONE_LINE)}: {message.translate(_ONE_LINE)}"
        if text not in self._seen:
            self._seen.add(text)
            self.items.append(text)

    def __bool__(self) -> bool:
        return bool(self.items)


class _Doc:
    """A merged scenario table with, for every path, the key it came from in the file."""

    def __init__(self, data: dict, origin: dict[tuple, tuple]):
        self.data = data
        self.origin = origin

    def where(self, path: tuple) -> str:
        for n in range(len(path), -1, -1):
            o = self.origin.get(path[:n])
            if o is not None:
                return _key(o + path[n:])
        return _key(path)

    def get(self, path: tuple, default: Any = None) -> Any:
        node: Any = self.data
        for p in path:
            if isinstance(node, dict) and p in node:
                node = node[p]
            else:
                return default
        return node


def _record_origin(value: Any, path: tuple, src: tuple, origin: dict) -> None:
    origin[path] = src
    if isinstance(value, dict):
        for k, v in value.items():
            _record_origin(v, path + (k,), src + (k,), origin)


def _merge(base: dict, patch: dict, path: tuple, src: tuple, origin: dict) -> dict:
    """Deep-merge ``patch`` into a copy of ``base``: tables merge, other values replace."""
    out = dict(base)
    for k, v in patch.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v, path + (k,), src + (k,), origin)
        else:
            out[k] = v
            _record_origin(v, path + (k,), src + (k,), origin)
    return out


def _parse_case_name(template: str, factors: list[str]):
    """Split a ``study.case_name`` template into (literal text, factor or None) pieces.

    Only bare ``{factor}`` fields are allowed: no conversion, format spec, attribute or
    index (``str.format`` would build whatever string a spec asks for, of any size).
    Returns ``(pieces, None)`` or ``(None, why)``.
    """
    try:
        parsed = list(string.Formatter().parse(template))
    except ValueError as exc:                             # a single '{' or '}'
        return None, f"cannot fill the template {_show(template)}: {exc}"
    pieces: list[tuple[str, str | None]] = []
    for literal, fname, spec, conversion in parsed:
        if fname is None:
            pieces.append((literal, None))
            continue
        if not spec and conversion is None and fname in factors:
            pieces.append((literal, fname))
            continue
        if spec or conversion is not None or not _NAME_RE.fullmatch(fname):
            whole = "{" + fname + (f"!{conversion}" if conversion else "") + \
                    (f":{spec}" if spec else "") + "}"
            return None, (f"only {{factor}} fields are allowed (factors: {_names(factors)}), "
                          f"got {_show(whole)}")
        return None, (f"cannot fill the template {_show(template)}: unknown field "
                      f"{_show(fname)} (factors: {_names(factors)})")
    return pieces, None


# ----------------------------------------------------------------------------- loading

def load_scenario(path: str | Path, *, fmu_dir: Path | None = None,
                  prepare: Callable[[list[str]], None] | None = None) -> Scenario:
    """Read, expand and check a scenario file.

    Parameters
    ----------
    path : scenario TOML file.
    fmu_dir : folder of the project FMUs (default :func:`project_fmu_dir`).
    prepare : called with the project FMU names the scenario uses once the file's
        structure is sound and before any model description is read; the CLI
        builds missing or stale FMUs there.

    Raises
    ------
    ScenarioError
        with every problem found, each as ``file: key: message``.
    """
    path = Path(path)
    probs = _Problems(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        probs.add("(file)", f"cannot read the scenario: {exc.strerror or exc}")
        raise ScenarioError(probs.items)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        probs.add("(file)", f"not UTF-8 text: {exc}")
        raise ScenarioError(probs.items)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        probs.add(*_toml_problem(text, str(exc)))
        raise ScenarioError(probs.items)
    except ValueError as exc:       # an integer of more digits than Python converts
        m = re.search(r"[0-9][0-9_]{4300,}", text)
        line = text.count("\n", 0, m.start()) + 1 if m else None
        probs.add("(file)", f"invalid TOML: an integer too large to read: {_clip(str(exc))}"
                            + (f" (at line {line})" if line else ""))
        raise ScenarioError(probs.items)
    sha256 = hashlib.sha256(raw).hexdigest()

    # ---- the structure (keys, types, ranges): the declarative schema
    found, data = verdicts.validated(data, sha256)
    for p, message in found:
        probs.add(_key(p), message)
    base_origin: dict[tuple, tuple] = {}
    _record_origin(data, (), (), base_origin)
    top = _Doc(data, base_origin)

    name = data.get("name", path.stem)
    if not isinstance(name, str):
        name = path.stem
    description = data.get("description", "")
    if not isinstance(description, str):
        description = ""

    # ---- study: factors and their levels
    study = data.get("study", {})
    factors: dict[str, dict[str, dict]] = {}
    if isinstance(study, dict) and "study" in data:
        fac = study.get("factors", {})
        if isinstance(fac, dict):
            if not fac:
                probs.add("study.factors", "a study needs at least one factor with levels")
            for fname, levels in fac.items():
                if isinstance(levels, dict):
                    factors[fname] = {lname: patch for lname, patch in levels.items()
                                      if isinstance(patch, dict)}

    # ---- expand into cases: one merged document per combination of levels
    docs: list[tuple[str, dict[str, str], _Doc]] = []
    base = {k: v for k, v in data.items() if k not in ("study", "name")} \
        if isinstance(data, dict) else {}
    template = study.get("case_name") if isinstance(study, dict) else None
    if template is not None and not isinstance(template, str):
        probs.add("study.case_name", f"must be a string, got {_typename(template)}")
        template = None
    fnames = list(factors)
    pieces = None
    if fnames and template:
        pieces, why = _parse_case_name(template, fnames)
        if pieces is None:
            probs.add("study.case_name", why)
    n_cases = math.prod(len(factors[f]) for f in fnames)
    if n_cases > MAX_CASES:
        probs.add("study.factors", f"the study expands into {n_cases} cases, more than "
                                   f"{MAX_CASES}")
        fnames = []
    combos = list(itertools.product(*(list(factors[f]) for f in fnames))) if fnames else [()]
    seen_names: dict[str, dict] = {}
    for combo in combos:
        levels = dict(zip(fnames, combo))
        origin = dict(base_origin)
        merged = base
        for f, lv in levels.items():
            merged = _merge(merged, factors[f][lv], (), ("study", "factors", f, lv), origin)
        if not fnames:
            cname = name
        elif pieces is not None:
            cname = "".join(lit + (levels[f] if f is not None else "") for lit, f in pieces)
        else:
            cname = "-".join(combo)
        if not _FILE_NAME_RE.fullmatch(cname):
            probs.add("study.case_name", f"case name {_show(cname)} is not a valid file name")
        if cname in seen_names:
            probs.add("study.case_name", f"two cases are both named {_show(cname)} "
                                         f"({_show(seen_names[cname])} and {_show(levels)})")
        seen_names[cname] = levels
        docs.append((cname, levels, _Doc(merged, origin)))

    # ---- first pass: structure, times, FMU references
    fmu_dir = Path(fmu_dir) if fmu_dir is not None else None
    known_models = project_models()
    parsed = []
    for cname, levels, doc in docs:
        parsed.append((cname, levels, doc, _check_structure(doc, path, probs, known_models)))

    project_needed = sorted({ref for *_, st in parsed for kind, ref in st["fmu_refs"].values()
                             if kind == "project"})
    if prepare is not None and not probs and project_needed:
        prepare(project_needed)
    if fmu_dir is None and project_needed:
        try:
            fmu_dir = project_fmu_dir()
        except Exception:
            fmu_dir = Path("fmus") / "dist"

    # ---- FMU model descriptions
    infos: dict[str, FmuInfo | None] = {}

    def fmu_info(kind: str, ref: str, where: str) -> FmuInfo | None:
        p = (fmu_dir / f"{ref}.fmu") if kind == "project" else (path.parent / ref)
        k = str(p)
        if k not in infos:
            infos[k] = None
            try:
                # "does not exist", "is a directory", "is not a regular file (...)", "is not a zip archive"
                problem = archive_file_problem(p)
            except OSError as exc:             # a name too long for the file system, ...
                probs.add(where, f"cannot use the FMU path {_show(ref)}: "
                                 f"{exc.strerror or _clip(str(exc))}")
                return None
            if problem == "does not exist":
                hint = " (run `eha build`)" if kind == "project" else ""
                probs.add(where, f"FMU file {_show(str(p))} does not exist{hint}")
            elif problem == "is not a zip archive":
                probs.add(where, f"FMU file {_show(str(p))} is not an FMU (not a zip archive)")
            elif problem is not None:
                probs.add(where, f"FMU file {_show(str(p))} {problem}, not an FMU")
            else:
                try:
                    infos[k] = read_fmu_info(p)
                except Exception as exc:
                    probs.add(where, f"cannot read the FMU {_show(str(p))}: {_clip(str(exc))}")
        return infos[k]

    cases: list[Case] = []
    for cname, levels, doc, st in parsed:
        case = _check_case(cname, levels, doc, st, probs, fmu_info, description)
        if case is not None:
            cases.append(case)

    # ---- study-level settings: comparison, published values, figures
    compare = published = None
    figures: tuple[Figure, ...] = ()
    if isinstance(study, dict) and "study" in data:
        factor_levels = {f: list(ls) for f, ls in factors.items()}
        compare = _check_compare(study.get("compare"), factor_levels, top, probs)
        published = _check_published(study.get("published"), factor_levels, compare, top, probs)
        if n_cases <= MAX_CASES:                      # else the cases were not expanded
            figures = _check_figures(study.get("figures"), cases, seen_names, top, probs)
    else:
        factor_levels = {}

    if probs:
        raise ScenarioError(probs.items)
    return Scenario(name, path, sha256, description, cases, factor_levels, compare, published,
                    figures)


def _check_structure(doc: _Doc, file: Path, probs: _Problems, known_models: list[str]) -> dict:
    """Check what needs no FMU but more than one key (the schema checked each key alone);
    return the pieces found. A value the schema refused is :data:`INVALID` here."""
    d = doc.data
    st: dict[str, Any] = {"fmu_refs": {}, "experiment": None}

    # experiment
    exp = d.get("experiment")
    if exp is None:
        probs.add("experiment", "missing: the scenario needs [experiment] with stop and step")
    elif isinstance(exp, dict):
        vals = {}
        for k in _EXPERIMENT_KEYS:
            if k not in exp:
                if k in DEFAULTS:
                    vals[k] = DEFAULTS[k]
                else:
                    probs.add(doc.where(("experiment",)) + "." + k, "missing")
            elif exp[k] is not INVALID:
                vals[k] = float(exp[k])
        if "start" in vals and "stop" in vals and not vals["stop"] > vals["start"]:
            probs.add(doc.where(("experiment", "stop")),
                      f"must be greater than start ({vals['start']!r}), got {vals['stop']!r}")
        elif len(vals) == 4:
            span = vals["stop"] - vals["start"]
            n = span / vals["step"]
            if vals["step"] > span:
                probs.add(doc.where(("experiment", "step")),
                          f"the step {vals['step']!r} is longer than the run ({span!r} s)")
            elif not (math.isfinite(span) and n <= MAX_STEPS):
                probs.add(doc.where(("experiment", "step")),
                          f"too many communication steps: (stop - start) / step = {n!r} "
                          f"(at most {MAX_STEPS:.0e})")
            elif abs(n - round(n)) > 1e-9 * max(1.0, n):
                probs.add(doc.where(("experiment", "step")),
                          f"inconsistent times: (stop - start) / step = {n!r} is not a whole "
                          "number of steps")
            else:
                st["experiment"] = Experiment(vals["start"], vals["stop"], vals["step"],
                                              vals["tolerance"])

    # master
    mst = d.get("master", {})
    st["algorithm"] = DEFAULTS["algorithm"]
    st["order"] = None
    if isinstance(mst, dict):
        if isinstance(mst.get("algorithm"), str):
            st["algorithm"] = mst["algorithm"]
        if isinstance(mst.get("order"), list):
            st["order"] = mst["order"]

    # components
    comps = d.get("components")
    st["components"] = {}
    if comps is None or comps == {}:
        probs.add("components", "missing: the scenario needs at least one [components.NAME]")
    elif isinstance(comps, dict):
        for cname, c in comps.items():
            cpath = ("components", cname)
            if not isinstance(c, dict):
                continue
            st["components"][cname] = c
            ref = c.get("fmu")
            if ref is None:
                probs.add(doc.where(cpath) + ".fmu", "missing: name a project FMU "
                          f"({', '.join(known_models) or 'see eha build'}) or a .fmu file")
            elif ref is INVALID:
                pass
            elif ref.lower().endswith(".fmu") or "/" in ref or "\\" in ref:
                st["fmu_refs"][cname] = ("file", ref)
            elif known_models and ref not in known_models:
                probs.add(doc.where(cpath + ("fmu",)),
                          f"unknown project FMU {_show(ref)} (known: {', '.join(known_models)}); "
                          "give a path ending in .fmu for another FMU")
            else:
                st["fmu_refs"][cname] = ("project", ref)
            every = c.get("every", 1)
            if every is not INVALID and st["experiment"] is not None:
                for p, message in check.every_problems(cname, every, st["experiment"]):
                    probs.add(doc.where(p), message)
    if st["order"] is not None and st["components"]:
        order = st["order"]
        for o in order:
            if o not in st["components"]:
                probs.add(doc.where(("master", "order")), f"unknown component {_show(o)} "
                          f"(components: {_names(st['components'])})")
        for c in st["components"]:
            if order.count(c) != 1:
                probs.add(doc.where(("master", "order")),
                          f"component {_show(c)} must appear exactly once, appears "
                          f"{order.count(c)} times")

    # connections
    conns = d.get("connections", [])
    st["connections"] = []
    if isinstance(conns, list):
        for i, s in enumerate(conns):
            if s is INVALID:                          # refused by the schema
                continue
            try:
                st["connections"].append((i, Connection.parse(s)))
            except ValueError:       # \x1c-\x1f: \s to Python's re, not to the schema's engine
                probs.add(doc.where(("connections", i)),
                          f'must read "component.variable -> component.variable", got {_show(s)}')

    # metrics
    met = d.get("metrics")
    st["metrics"] = None
    if isinstance(met, dict):
        ok = True
        for k, message in (("kind", f"must be one of {', '.join(METRIC_KINDS)}, got None"),
                           ("reference", 'must be "component.variable", got None'),
                           ("output", 'must be "component.variable", got None')):
            if k not in met:
                probs.add(f"metrics.{k}", message)
                ok = False
        if any(v is INVALID for v in met.values()):
            ok = False
        window = met.get("window")
        if window is not None and ok:
            window = _check_window(window, st["experiment"], doc.where(("metrics", "window")),
                                   probs)
            ok = window is not None
        if ok:
            step_time = met.get("step_time")
            st["metrics"] = MetricsSpec(met["kind"], met["reference"], met["output"], window,
                                        tuple(met.get("pressures", ())),
                                        None if step_time is None else float(step_time))
    return st


def _check_window(window: Any, exp: Experiment | None, where: str, probs: _Problems):
    """A window [t0, t1] the schema let through (two finite numbers): t1 > t0, inside the run."""
    t0, t1 = float(window[0]), float(window[1])
    if not t1 > t0:
        probs.add(where, f"t1 must be greater than t0, got {_show(window)}")
        return None
    if exp is not None and (t0 < exp.start or t1 > exp.stop + 1e-9 * abs(exp.stop)):
        probs.add(where, f"{_show(window)} lies outside the run [{exp.start!r}, {exp.stop!r}]")
        return None
    return (t0, t1)


_TYPE_OK = {
    "Real": lambda v: _is_number(v),
    "Integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
    "Enumeration": lambda v: isinstance(v, int) and not isinstance(v, bool),
    "Boolean": lambda v: isinstance(v, bool),
    "String": lambda v: isinstance(v, str),
}


def _check_value(var: Variable, value: Any, where: str, probs: _Problems) -> bool:
    check = _TYPE_OK.get(var.type)
    if check is None:
        probs.add(where, f"variable {_show(var.name)} has type {var.type}, which cannot be set")
        return False
    if not check(value):
        probs.add(where, f"type mismatch: {_show(var.name)} is {var.type}, got {_typename(value)} "
                         f"({_show(value)})")
        return False
    if var.type == "Real" and not _finite_number(value):
        probs.add(where, f"must be a finite number, got {_show(value)}")
        return False
    if var.type in ("Integer", "Enumeration") and not INT_RANGE[0] <= value <= INT_RANGE[1]:
        probs.add(where, f"must be a 32-bit integer (from {INT_RANGE[0]} to {INT_RANGE[1]}), "
                         f"got {_show(value)}")
        return False
    return True


def _check_case(cname: str, levels: dict, doc: _Doc, st: dict, probs: _Problems,
                fmu_info: Callable, description: str) -> Case | None:
    """Second pass: check a case against the FMUs' model descriptions."""
    comps: dict[str, dict] = st["components"]
    infos: dict[str, FmuInfo] = {}
    for c, (kind, ref) in st["fmu_refs"].items():
        info = fmu_info(kind, ref, doc.where(("components", c, "fmu")))
        if info is not None:
            infos[c] = info
    ok = st["experiment"] is not None and len(infos) == len(comps) == len(st["fmu_refs"])
    fmus = {c: infos.get(c) for c in comps}

    def report(found: list) -> bool:
        """Add the model checker's (path, message) problems under their file keys."""
        for path, message in found:
            probs.add(doc.where(path), message)
        return not found

    def var_of(comp: str, var: str, path: tuple) -> Variable | None:
        v, found = check.variable_of(fmus, comp, var, path)
        report(found)
        return v

    # parameters and input values
    params_out: dict[str, dict] = {}
    inputs_out: dict[str, dict] = {}
    for c, spec in comps.items():
        info = infos.get(c)
        params_out[c], inputs_out[c] = {}, {}
        if info is None:
            continue
        for tbl, want in (("parameters", ("parameter",)), ("inputs", ("input",))):
            values = spec.get(tbl, {})
            if not isinstance(values, dict):
                continue
            for pname, value in values.items():
                where = doc.where(("components", c, tbl, pname))
                if value is INVALID:                  # refused by the schema
                    ok = False
                    continue
                v = info.variables.get(pname)
                if v is None:
                    names = [x.name for x in info.variables.values() if x.causality in want]
                    probs.add(where, f"{_name(info.model_name)} has no {want[0]} {_show(pname)} "
                                     f"({want[0]}s: {_names(names) or 'none'})")
                    ok = False
                    continue
                if v.causality not in want:
                    hint = {"input": "an input: set it under inputs or connect it",
                            "parameter": "a parameter: set it under parameters"}.get(
                        v.causality, f"{v.causality}, which cannot be set")
                    probs.add(where, f"causality mismatch: {_show(pname)} is {hint}")
                    ok = False
                    continue
                if not report(check.settable_problems(c, tbl, v)):
                    ok = False
                    continue
                if not _check_value(v, value, where, probs):
                    ok = False
                    continue
                (params_out if tbl == "parameters" else inputs_out)[c][pname] = value

    # connections
    connections: list[Connection] = []
    driven: dict[tuple[str, str], str] = {}
    for i, conn in st["connections"]:
        where = doc.where(("connections", i))
        sv = var_of(conn.src, conn.src_var, ("connections", i))
        dv = var_of(conn.dst, conn.dst_var, ("connections", i))
        if sv is None or dv is None:
            ok = False
            if dv is not None and dv.causality == "input":
                # the source's problem (its FMU did not load, no such variable) is reported;
                # the input is connected all the same: no "not connected" line follows
                driven.setdefault((conn.dst, conn.dst_var), where)
            continue
        bad = False
        if sv.causality != "output":
            probs.add(where, f"causality mismatch: the source {_ref(conn.src, conn.src_var)} is "
                             f"{sv.causality}, not an output")
            bad = True
        if dv.causality != "input":
            probs.add(where, f"causality mismatch: the target {_ref(conn.dst, conn.dst_var)} is "
                             f"{dv.causality}, not an input")
            bad = True
        if not report(check.connection_type_problems(i, conn, sv, dv)):
            bad = True
        target = (conn.dst, conn.dst_var)
        if target in driven:
            probs.add(where, f"input {_ref(conn.dst, conn.dst_var)} is driven twice "
                             f"(also by {driven[target]})")
            bad = True
        elif conn.dst_var in inputs_out.get(conn.dst, {}):
            probs.add(where, f"input {_ref(conn.dst, conn.dst_var)} is driven twice: connected "
                             f"here and given a value at "
                             f"{doc.where(('components', conn.dst, 'inputs', conn.dst_var))}")
            bad = True
        driven.setdefault(target, where)
        if bad:
            ok = False
        else:
            connections.append(conn)

    # every input connected or given a value
    for c, info in infos.items():
        for v in info.of_causality("input"):
            if (c, v.name) not in driven and v.name not in inputs_out[c]:
                probs.add(doc.where(("components", c)),
                          f"input {_ref(c, v.name)} is not connected and has no value: connect "
                          f"it or set {_key(('components', c, 'inputs', v.name))}")
                ok = False

    # record lists
    records: dict[str, list[str]] = {}
    for c, spec in comps.items():
        info = infos.get(c)
        rec = spec.get("record", [])
        records[c] = []
        if info is None:
            continue
        if rec == "outputs":
            records[c] = [v.name for v in info.of_causality("output", "Real")]
        elif isinstance(rec, list):
            ok = report(check.record_problems(c, info, rec)) and ok
            records[c] = list(dict.fromkeys(rec))

    # metrics variables (added to the record)
    metrics: MetricsSpec | None = st["metrics"]
    if metrics is not None:
        if report(check.metrics_problems(metrics, fmus, st["experiment"])):
            for comp, var in check.metrics_record(metrics):
                if var not in records[comp]:
                    records[comp].append(var)
        else:
            ok = False
    elif "metrics" in doc.data:
        ok = False

    if not ok:
        return None
    order = tuple(st["order"]) if st["order"] is not None else tuple(comps)
    components = {c: Component(c, infos[c], params_out[c], inputs_out[c], tuple(records[c]),
                               comps[c].get("every", 1)) for c in comps}
    desc = doc.data.get("description", description)
    return Case(cname, dict(levels), st["experiment"], st["algorithm"], order, components,
                tuple(connections), metrics, desc if isinstance(desc, str) else description)


def _parse_pair(s: Any) -> tuple[str, str] | None:
    if not isinstance(s, str) or s.count("-") != 1:
        return None
    a, b = s.split("-")
    return (a, b) if a and b else None


def _valid(table: Any) -> bool:
    """A table the schema let through whole (no value of it refused)."""
    return isinstance(table, dict) and all(v is not INVALID for v in table.values())


def _check_compare(cmp: Any, factors: dict[str, list[str]], doc: _Doc,
                   probs: _Problems) -> Compare | None:
    if not isinstance(cmp, dict):
        return None
    path = ("study", "compare")
    ok = _valid(cmp)
    factor = cmp.get("factor")
    if factor is None:
        probs.add(_key(path + ("factor",)), f"must be a factor name ({_names(factors)}), "
                                            f"got {_typename(factor)}")
        ok = False
    elif isinstance(factor, str) and factor not in factors:
        probs.add(_key(path + ("factor",)), f"must name a factor of the study "
                                            f"({_names(factors)}), got {_show(factor)}")
        ok = False
    metric = cmp.get("metric", "max_abs_error_m")
    where = cmp.get("where", {})
    for f, lv in (where.items() if isinstance(where, dict) else ()):
        if f not in factors or f == factor:
            probs.add(_key(path + ("where", f)), f"must name another factor of the study, "
                                                 f"got {_show(f)}")
            ok = False
        elif lv not in factors[f]:
            probs.add(_key(path + ("where", f)), f"factor {_show(f)} has no level {_show(lv)} "
                                                 f"(levels: {_names(factors[f])})")
            ok = False
    if ok:
        free = [f for f in factors if f != factor and f not in where]
        if free:
            probs.add(_key(path + ("where",)), f"must fix every other factor; missing: "
                                               f"{_names(free)}")
            ok = False
    pairs = []
    raw = cmp.get("pairs", [])
    for i, s in enumerate(raw if isinstance(raw, list) else ()):
        pair = _parse_pair(s)
        if pair is None:
            continue                                  # refused by the schema
        if isinstance(factor, str) and factor in factors and \
                not all(p in factors[factor] for p in pair):
            probs.add(_key(path + ("pairs",)) + f"[{i}]",
                      f"{_show(s)} names a level that factor {_show(factor)} does not have "
                      f"(levels: {_names(factors[factor])})")
            ok = False
        else:
            pairs.append(pair)
    return Compare(factor, metric, dict(where), tuple(pairs)) if ok else None


def _check_published(pub: Any, factors: dict[str, list[str]], cmp: Compare | None, doc: _Doc,
                     probs: _Problems) -> Published | None:
    if not isinstance(pub, dict):
        return None
    path = ("study", "published")
    ok = _valid(pub)
    out: dict[str, dict[str, float]] = {"values": {}, "eta_pct": {}}
    for tbl in out:
        t = pub.get(tbl, {})
        for k, v in (t.items() if isinstance(t, dict) else ()):
            if v is INVALID or (tbl == "eta_pct" and _parse_pair(k) is None):
                ok = False                            # refused by the schema
            elif tbl == "values" and cmp is not None and k not in factors.get(cmp.factor, []):
                probs.add(_key(path + (tbl, k)),
                          f"{_show(k)} is not a level of factor {_show(cmp.factor)}")
                ok = False
            else:
                out[tbl][k] = float(v)
    if not ok:
        return None
    return Published(pub.get("source", ""), pub.get("metric", "max_abs_error_m"),
                     out["values"], out["eta_pct"])


def _check_figures(figs: Any, cases: list[Case], case_names: dict, doc: _Doc,
                   probs: _Problems) -> tuple[Figure, ...]:
    if not isinstance(figs, list):
        return ()
    by_name = {c.name: c for c in cases}
    out = []
    for i, f in enumerate(figs):
        path = ("study", "figures", i)
        if not isinstance(f, dict):
            continue
        ok = _valid(f)
        file, kind = f.get("file"), f.get("kind")
        if file is None:
            probs.add(_key(path + ("file",)), "must be a file name ending in .png, got None")
            ok = False
        if kind is None:
            probs.add(_key(path + ("kind",)),
                      f"must be one of {', '.join(FIGURE_KINDS)}, got None")
            ok = False
        fcases = f.get("cases")
        if fcases is None:
            probs.add(_key(path + ("cases",)), "must be a non-empty array of case names")
            ok = False
        fcases = fcases if isinstance(fcases, list) else []
        for j, c in enumerate(fcases):
            if not isinstance(c, str):
                continue                              # refused by the schema
            if c not in case_names:
                probs.add(_key(path + ("cases",)) + f"[{j}]",
                          f"unknown case {_show(c)} (cases: {_names(case_names)})")
                ok = False
            elif c in by_name and kind in ("response", "error") and by_name[c].metrics is None:
                probs.add(_key(path + ("cases",)) + f"[{j}]",
                          f"case {_show(c)} has no [metrics] reference and output to plot")
                ok = False
        variables = f.get("variables", [])
        variables = variables if isinstance(variables, list) else []
        if kind == "gains" and not variables:
            probs.add(_key(path + ("variables",)), "a gains figure needs variables to plot")
            ok = False
        named = [c for c in fcases if isinstance(c, str)]
        for j, v in enumerate(variables):
            recorded = [c for c in named if c in by_name and v in by_name[c].record_columns]
            if fcases and not recorded and all(c in by_name for c in named) \
                    and len(named) == len(fcases):
                probs.add(_key(path + ("variables",)) + f"[{j}]",
                          f"{_show(v)} is not recorded in any of the figure's cases")
                ok = False
        window = None
        if isinstance(f.get("window"), list):
            window = _check_window(f["window"], None, _key(path + ("window",)), probs)
            ok = ok and window is not None
        if ok:
            out.append(Figure(file, kind, tuple(fcases), f.get("title", ""), tuple(variables),
                              window))
    names = [f.file for f in out]
    for n in set(names):
        if names.count(n) > 1:
            probs.add("study.figures", f"two figures write {_show(n)}")
    return tuple(out)
