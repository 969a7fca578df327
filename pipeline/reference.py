"""The reference of every config key, generated from the parameter declarations.

Nothing here describes a parameter: each row (key, type, default, unit, rule, meaning) is
:func:`pipeline.schema.parameter_table` of a declared :class:`aoa_ipp.schema.Params` class:

- the job's keys (:class:`pipeline.schema.JobParams`: ``runs``, ``seed``, ``out``, ...);
- ``scenario.*`` (:class:`aoa_ipp.simulate.ScenarioParams`), ``scenario.beacons.*`` of
  every registered beacon model, and the values each ``scenario=`` option of ``conf/``
  sets (composed by Hydra, as ``aoa-run`` composes them);
- ``planner.*`` and ``estimator.*`` of every registered planner and estimator, plugins
  included when installed (:mod:`aoa_ipp.registry`);
- ``runner.*`` (:class:`pipeline.schema.RunnerParams`) and the ``runner=`` options.

Three uses, one source: ``docs/CONFIG.md`` (:func:`markdown`, the built-in entries only, so
that the repository's copy does not depend on what is installed), ``aoa-run [OPTIONS]
--help`` (:func:`help_text`, the options that command line chooses, with their composed
values) and the suggestions of an unknown key (:func:`did_you_mean`)::

    python -m pipeline.reference --markdown      # the reference of this environment
    python -m pipeline.reference --update-doc    # rewrite docs/CONFIG.md (built-in entries)
"""
from __future__ import annotations

import argparse
import dataclasses
import difflib
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping, Optional

from aoa_ipp.registry import beacon_models
from aoa_ipp.simulate import ScenarioParams
from pipeline.schema import (CHOSEN_BY_NAME, DEFAULT_OPTION, JobParams, RunnerParams,
                             _beacons_of_kind, conf_dir, parameter_table)

#: The document :func:`main` ``--update-doc`` rewrites.
CONFIG_DOC = Path(__file__).resolve().parents[1] / "docs" / "CONFIG.md"
#: The config groups whose options are files of ``conf/`` (the others come from registries).
FILE_GROUPS = ("scenario", "runner", "experiment")
#: Keys set by choosing an option (``planner=lsla`` sets ``planner.name``), not by hand.
CHOICE_KEYS = ("planner.name", "estimator.name")
REQUIRED = "required"


@dataclass
class Section:
    """One table of the reference: ``title``, an ``intro`` paragraph, its ``rows``
    (:func:`pipeline.schema.parameter_table` rows) and the ``option`` it belongs to
    (``("planner", "lsla")``; None for keys every config has)."""

    title: str
    intro: str
    rows: list[dict]
    option: Optional[tuple[str, str]] = None
    origin: str = ""


# ---------------------------------------------------------------------------------------
# What the reference holds


def value_text(value: Any) -> str:
    """A value as it is written on the command line (YAML/OmegaConf flow style)."""
    if value is dataclasses.MISSING:
        return REQUIRED
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return value if value else "''"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{k}: {value_text(v)}" for k, v in value.items()) + "}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(value_text(v) for v in value) + "]"
    return repr(value)


def _kind_row() -> dict:
    beacons = next(r for r in parameter_table(ScenarioParams, "scenario")
                   if r["name"] == "beacons")
    return {**beacons, "key": "scenario.beacons.kind", "name": "kind", "type": "str",
            "default": "random_waypoint", "rule": "one of " + ", ".join(beacon_models.names()),
            "doc": beacons["doc"] + "; the keys below are those of the chosen kind"}


def scenario_rows() -> list[dict]:
    """``scenario.*``: the scenario's own rows with ``scenario.beacons`` as its ``kind``."""
    rows = []
    for row in parameter_table(ScenarioParams, "scenario"):
        rows.append(_kind_row() if row["key"] == "scenario.beacons" else row)
    return rows


def beacon_sections() -> list[Section]:
    default = ScenarioParams().to_dict()["beacons"]
    out = []
    for name, spec in beacon_models.items():
        values = default if name == "random_waypoint" else None
        out.append(Section(f"scenario.beacons.kind={name}", spec.doc,
                           parameter_table(spec.params, "scenario.beacons", values),
                           option=("beacons", name)))
    return out


def option_section(group: str, name: str) -> Section:
    """The keys of option ``name`` of ``planner`` or ``estimator``."""
    registry = CHOSEN_BY_NAME[group]
    spec = registry.get(name)
    origin = registry.origin(name)
    rows = parameter_table(spec.params, group)
    if not rows:
        intro = f"{spec.doc}; no keys" if spec.doc else "no keys"
    else:
        intro = spec.doc
    return Section(f"{group}={name}", intro, rows, option=(group, name), origin=origin)


def option_names(group: str, builtin_only: bool = False) -> list[str]:
    registry = CHOSEN_BY_NAME[group]
    return [n for n in registry.names() if not (builtin_only and registry.origin(n))]


def job_section() -> Section:
    return Section("job", "The top-level keys (no prefix).", parameter_table(JobParams))


def runner_section() -> Section:
    return Section("runner", "How a cell's runs are executed; none of it changes the results "
                   "(none of these keys is part of a cell's directory name or config hash).",
                   parameter_table(RunnerParams, "runner"))


def flatten(value: Any, prefix: str = "") -> dict:
    """``{dotted key: value}`` of a nested mapping (lists are values)."""
    if not isinstance(value, Mapping):
        return {prefix: value}
    out = {}
    for k, v in value.items():
        out.update(flatten(v, f"{prefix}.{k}" if prefix else str(k)))
    return out


def compose_options(group: str, overrides: Iterable[str] = ()) -> dict:
    """``{option: its composed node of group}`` for every file option of ``group`` in
    ``conf/`` (composed as ``aoa-run GROUP=OPTION`` composes it, before validation)."""
    from hydra.types import RunMode
    from omegaconf import OmegaConf

    from pipeline.precheck import _Composer

    out = {}
    with _Composer() as composer:
        options = composer.hydra.config_loader.get_group_options(group)
        for option in options:
            cfg = composer.compose("config", [f"{group}={option}", *overrides], RunMode.RUN)
            node = OmegaConf.to_container(cfg[group], resolve=True)
            if group == "scenario":  # the beacons union: only the kind's own keys
                node["beacons"] = _beacons_of_kind(node["beacons"])
            out[option] = node
    return out


def option_comment(group: str, option: str) -> str:
    """The leading comment of ``conf/<group>/<option>.yaml`` as one paragraph."""
    lines = []
    for line in (Path(conf_dir()) / group / f"{option}.yaml").read_text().splitlines():
        if not line.startswith("#"):
            break
        text = line[1:].strip()
        if text.startswith("aoa-run ") or text.startswith("@package"):
            continue
        lines.append(text)
    return " ".join(t for t in lines if t)


def preset_table(group: str, rows: list[dict]) -> tuple[list[str], list[str], dict]:
    """What each file option of ``group`` sets beyond the defaults of ``rows``: (options,
    keys, ``{(option, key): value}``), keys in the order of ``rows``."""
    composed = compose_options(group)
    base = {r["key"]: r["default"] for r in rows}
    keys, values = [], {}
    for option, node in composed.items():
        for key, value in flatten(node, group).items():
            if base.get(key, dataclasses.MISSING) != value:
                values[(option, key)] = value
                if key not in keys:
                    keys.append(key)
    order = {k: i for i, k in enumerate(base)}
    seen = {k: i for i, k in enumerate(keys)}
    keys.sort(key=lambda k: (order.get(k, len(order)), seen[k]))
    return list(composed), keys, values


def scenario_and_beacon_rows() -> list[dict]:
    """``scenario.*`` with every beacon kind's rows after ``scenario.beacons.kind``."""
    out = []
    for row in scenario_rows():
        out.append(row)
        if row["key"] == "scenario.beacons.kind":
            out += [r for sec in beacon_sections() for r in sec.rows]
    return out


def sections(builtin_only: bool = False) -> list[Section]:
    """Every section of the reference, in the document's order."""
    out = [job_section(), Section("scenario", "", scenario_rows()), *beacon_sections()]
    for group in CHOSEN_BY_NAME:
        out += [option_section(group, n) for n in option_names(group, builtin_only)]
    out.append(runner_section())
    return out


def valid_keys(planner: Optional[str] = None, estimator: Optional[str] = None,
               beacons: Optional[str] = None) -> list[str]:
    """Every key a config with these options has (all options where None)."""
    chosen = {"planner": planner, "estimator": estimator, "beacons": beacons}
    keys = []
    for sec in sections():
        if sec.option is not None and chosen.get(sec.option[0]) not in (None, sec.option[1]):
            continue
        keys += [r["key"] for r in sec.rows if "[i]" not in r["key"]]
    return keys + ["planner", "estimator", "experiment", "scenario", "runner"]


def did_you_mean(key: str, valid: Iterable[str]) -> list[str]:
    """The valid keys nearest to the unknown ``key`` (difflib's ratio), best first.

    When the part before the last dot is a valid prefix (``planner`` of ``planner.ll``),
    only its own keys are candidates, compared by their last part; otherwise whole keys
    are. Only candidates close to the best one are kept."""
    valid = [k for k in dict.fromkeys(valid) if k not in CHOICE_KEYS]
    parent, _, leaf = key.rpartition(".")
    siblings = [k for k in valid if k.rpartition(".")[0] == parent and k != key]
    if parent and siblings:
        scored = [(difflib.SequenceMatcher(None, leaf, k.rpartition(".")[2]).ratio(), k)
                  for k in siblings]
    else:
        scored = [(difflib.SequenceMatcher(None, key, k).ratio(), k) for k in valid if k != key]
    scored = [(s, k) for s, k in scored if s >= 0.6]
    if not scored:
        return []
    best = max(s for s, _ in scored)
    return [k for s, k in sorted(scored, key=lambda x: -x[0]) if s >= best - 0.1][:3]


def unknown_key_rule(key: str, valid: Iterable[str]) -> str:
    """``"unknown key"``, with ``"; did you mean A or B?"`` when keys are near."""
    near = did_you_mean(key, valid)
    return "unknown key" + (f"; did you mean {' or '.join(near)}?" if near else "")


# ---------------------------------------------------------------------------------------
# docs/CONFIG.md


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|")


def _code(text: str) -> str:
    return f"`{text}`" if text else ""


def _row_markdown(row: Mapping) -> str:
    default = _code(value_text(row["default"])) if row["default"] is not dataclasses.MISSING \
        else REQUIRED
    if row["type"].startswith("{"):
        default = "its keys below"
    return (f"| {_code(row['key'])} | {_cell(row['type'])} | {_cell(default)} | "
            f"{_cell(row['unit'])} | {_cell(row['rule'])} | {_cell(row['doc'])} |")


TABLE_HEAD = ["| key | type | default | unit | rule | meaning |", "|---|---|---|---|---|---|"]


def _table(rows: list[dict]) -> list[str]:
    return TABLE_HEAD + [_row_markdown(r) for r in rows]


def _preset_markdown(group: str, rows: list[dict]) -> list[str]:
    options, keys, values = preset_table(group, rows)
    lines = ["| key | " + " | ".join(f"`{group}={o}`" for o in options) + " |",
             "|---|" + "---|" * len(options)]
    for key in keys:
        cells = [_code(value_text(values[(o, key)])) if (o, key) in values else ""
                 for o in options]
        lines.append(f"| `{key}` | " + " | ".join(_cell(c) for c in cells) + " |")
    lines.append("")
    lines += [f"- `{group}={o}`: {option_comment(group, o)}" for o in options]
    return lines


def markdown(builtin_only: bool = True) -> str:
    """``docs/CONFIG.md``: every key of the job, every scenario, beacon model, planner,
    estimator and the runner (``builtin_only=False``: plugins of this environment too)."""
    secs = {s.title: s for s in sections(builtin_only)}
    out = ["# Configuration reference", "",
           "Every key `aoa-run` accepts: its type, default, unit, rule and meaning. This file "
           "is generated from the parameter declarations (`param(...)` in `aoa_ipp/` and "
           "`pipeline/schema.py`) by `python -m pipeline.reference --update-doc`; do not "
           "edit it by hand. `aoa-run [GROUP=OPTION ...] --help` prints the same for the "
           "options a command line chooses, with the values it composes (e.g. "
           "`aoa-run planner=tree --help`).", "",
           "A key is set on the command line as `key=value` (`planner.l=4`, "
           "`scenario.x0=[0,-30,3.14]`, `runner.workers=null`), an option of a group as "
           "`group=option` (`scenario=s4`, `planner=rig`). An unknown key, a value of the "
           "wrong type or one outside its rule stops `aoa-run` before anything runs: one "
           "line `aoa-run: error: <key>: <rule>`, exit status 2, nothing written.", "",
           "Planners and estimators of installed plugins have their keys in `aoa-run "
           "planner=NAME --help` and in `python -m pipeline.reference --markdown`; this "
           "file lists the built-in ones.", ""]
    out += ["## Job", "", secs["job"].intro, "", *_table(secs["job"].rows), ""]
    out += ["## Scenario", "",
            "`scenario.*`: the vehicle model, the sensor, the start, the prior and the beacons "
            "of a run. The defaults are the paper's scenario 1; what each `scenario=` option "
            "sets instead is in the table Scenario options below.", "", *_table(secs["scenario"].rows), ""]
    for name in beacon_models.names():
        sec = secs[f"scenario.beacons.kind={name}"]
        out += [f"### `{sec.title}`", "", f"{sec.intro}.", "", *_table(sec.rows), ""]
    out += ["### Scenario options", "",
            "The values each `scenario=` option of `conf/scenario/` sets; an empty cell is "
            "the default above.", "",
            *_preset_markdown("scenario", scenario_and_beacon_rows()), ""]
    titles = {"planner": "Planners", "estimator": "Estimators"}
    for group in CHOSEN_BY_NAME:
        names = option_names(group, builtin_only)
        default = DEFAULT_OPTION.get(group) or _config_default(group)
        out += [f"## {titles[group]}", "",
                f"`{group}=NAME` chooses one of {', '.join(f'`{n}`' for n in names)} "
                f"(default `{default}`); its keys are `{group}.*`.", ""]
        for name in names:
            sec = secs[f"{group}={name}"]
            origin = f" Plugin: {sec.origin}." if sec.origin else ""
            intro = f"{sec.intro}." if sec.intro else ""
            out += [f"### `{sec.title}`", "", f"{intro}{origin}".strip(), ""]
            if sec.rows:
                out += [*_table(sec.rows), ""]
    runner = secs["runner"]
    out += ["## Runner", "", runner.intro, "", *_table(runner.rows), "",
            "### Runner options", "",
            *_preset_markdown("runner", runner.rows), ""]
    return "\n".join(out).rstrip("\n") + "\n"


def _config_default(group: str) -> str:
    """The option ``conf/config.yaml``'s defaults list chooses for ``group``."""
    text = (Path(conf_dir()) / "config.yaml").read_text()
    m = re.search(rf"^\s*-\s*{group}:\s*(\w+)", text, re.M)
    return m.group(1) if m else ""


# ---------------------------------------------------------------------------------------
# aoa-run --help


def _row_text(row: Mapping, value: Any = dataclasses.MISSING) -> list[str]:
    shown = row["default"] if value is dataclasses.MISSING else value
    if row["type"].startswith("{"):
        head = f"  {row['key']}: {row['type']}"
    else:
        head = f"  {row['key']} = {value_text(shown)}"
        head += f"   ({row['type']}" + (f"; {row['unit']}" if row["unit"] else "") + \
            (f"; {row['rule']}" if row["rule"] else "") + ")"
    return [head] + ([f"      {row['doc']}"] if row["doc"] else [])


def _lookup(config: Mapping, key: str) -> Any:
    node: Any = config
    for part in key.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return dataclasses.MISSING
        node = node[part]
    return node


def keys_text(configs: list[dict]) -> str:
    """The key listing of ``aoa-run --help`` for resolved ``configs`` (the cells of a
    command line): the job, the chosen scenario and beacon kind, every chosen planner and
    estimator, the runner; values are those of the first cell with that option."""
    first = configs[0]
    kinds = dict.fromkeys(c["scenario"]["beacons"]["kind"] for c in configs)
    chosen = {g: dict.fromkeys(c[g]["name"] for c in configs) for g in CHOSEN_BY_NAME}

    def block(title: str, rows: list[dict], config: Mapping) -> list[str]:
        lines = [f"{title}:"]
        for row in rows:
            lines += _row_text(row, _lookup(config, row["key"]) if "[i]" not in row["key"]
                               else dataclasses.MISSING)
        return lines + [""]

    out = block("job", job_section().rows, first)
    out += block(f"scenario (scenario={first['scenario']['name']})", scenario_rows(), first)
    by_kind = {s.option[1]: s for s in beacon_sections()}
    for kind in kinds:
        config = next(c for c in configs if c["scenario"]["beacons"]["kind"] == kind)
        out += block(f"scenario.beacons (kind={kind})", by_kind[kind].rows, config)
    for group, names in chosen.items():
        for name in names:
            sec = option_section(group, name)
            config = next(c for c in configs if c[group]["name"] == name)
            notes = [n for n in (sec.intro, f"plugin: {sec.origin}" if sec.origin else "") if n]
            what = f"{group}={name}" + (f" -- {'; '.join(notes)}" if notes else "")
            if not sec.rows:
                out += [what, ""]
                continue
            out += block(what, sec.rows, config)
    out += block("runner", runner_section().rows, first)
    return "\n".join(out).rstrip("\n") + "\n"


def group_options() -> dict:
    """``{group: [options]}`` of every config group ``aoa-run`` chooses from."""
    from pipeline.precheck import _Composer

    with _Composer() as composer:
        loader = composer.hydra.config_loader
        out = {g: list(loader.get_group_options(g)) for g in FILE_GROUPS}
    for group in CHOSEN_BY_NAME:
        out[group] = option_names(group)
    return {g: out[g] for g in ("scenario", "planner", "estimator", "runner", "experiment")}


def help_text(argv: list[str]) -> str:
    """``aoa-run [ARGS] --help``: usage, aoa-run's own flags, the config groups and the
    keys of the options ``argv`` chooses. ``argv`` is composed as a sweep (``-m`` or not)
    so that every cell's options are shown; raises :class:`pipeline.schema.ConfigError`
    for a command line that does not compose."""
    from pipeline.app import EXIT_STATUS, OWN_FLAGS
    from pipeline.precheck import precheck_cells

    args = [a for a in argv if a not in ("-m", "--multirun")]
    cells = precheck_cells(["-m", *args])
    configs = [c.config for c in cells]
    chosen = {"scenario": {c["scenario"]["name"] for c in configs},
              "runner": {c["runner"]["kind"] for c in configs},
              "experiment": {c["experiment"] for c in configs if c["experiment"]}}
    for group in CHOSEN_BY_NAME:
        chosen[group] = {c[group]["name"] for c in configs}
    lines = ["usage: aoa-run [-m] [--dry-run] [--recompute] [GROUP=OPTION ...] [KEY=VALUE ...]",
             "",
             "Run Monte Carlo runs of one config (a cell) into its directory, or with -m every "
             "cell of a sweep (KEY=a,b,... or an experiment's sweep). A command run again "
             "resumes: runs already written are kept.", "",
             "aoa-run's flags:"]
    width = max(len(f) for f, _ in OWN_FLAGS)
    lines += [f"  {f:<{width}}  {h}" for f, h in OWN_FLAGS]
    lines += ["", "config groups (GROUP=OPTION; * = chosen by this command line):"]
    for group, options in group_options().items():
        marked = [f"{o}*" if o in chosen.get(group, ()) else o for o in options]
        lines.append(f"  {group}: {', '.join(marked)}")
    lines += ["", "exit status:"]
    lines += [f"  {code:<3}  {text}" for code, text in EXIT_STATUS.items()]
    n = len(configs)
    lines += ["", "keys (KEY=VALUE; the value this command line composes"
              + (f" for the first of its {n} cells" if n > 1 else "")
              + ", then type; unit; rule, and the meaning; every option's keys: "
              "docs/CONFIG.md):", "", keys_text(configs)]
    return "\n".join(lines).rstrip("\n") + "\n"


#: docs/RUNNING.md, whose exit-status table :func:`exit_status_markdown` writes
RUNNING_DOC = CONFIG_DOC.with_name("RUNNING.md")
EXIT_BEGIN, EXIT_END = "<!-- exit-status:begin -->", "<!-- exit-status:end -->"


def exit_status_markdown() -> str:
    """aoa-run's exit statuses (``pipeline.app.EXIT_STATUS``, which ``--help`` prints too) as
    the table of docs/RUNNING.md."""
    from pipeline.app import EXIT_STATUS

    rows = [f"| {code} | {text} |" for code, text in sorted(EXIT_STATUS.items())]
    return "\n".join(["| exit status | meaning |", "|---|---|", *rows]) + "\n"


def update_running(text: str) -> str:
    """``text`` (docs/RUNNING.md) with its exit-status table rewritten."""
    if text.count(EXIT_BEGIN) != 1 or text.count(EXIT_END) != 1:
        raise ValueError(f"needs one {EXIT_BEGIN} ... {EXIT_END} pair")
    head, rest = text.split(EXIT_BEGIN)
    return f"{head}{EXIT_BEGIN}\n{exit_status_markdown()}{EXIT_END}{rest.split(EXIT_END)[1]}"


# ---------------------------------------------------------------------------------------
# command line


def main(argv: list[str] | None = None) -> int:
    """``python -m pipeline.reference --markdown | --update-doc [PATH] | --update-running [PATH]``."""
    from pipeline.atomic import atomic_write

    parser = argparse.ArgumentParser(
        prog="python -m pipeline.reference",
        description="The reference of every aoa-run config key (docs/CONFIG.md), generated "
                    "from the parameter declarations.")
    what = parser.add_mutually_exclusive_group(required=True)
    what.add_argument("--markdown", action="store_true",
                      help="print the reference of this environment (installed plugins too)")
    what.add_argument("--update-doc", nargs="?", const=CONFIG_DOC, type=Path, metavar="PATH",
                      help="rewrite PATH with the built-in entries (default: docs/CONFIG.md "
                           "of this checkout)")
    what.add_argument("--update-running", nargs="?", const=RUNNING_DOC, type=Path,
                      metavar="PATH", help="rewrite the exit-status table of PATH (default: "
                                           "docs/RUNNING.md of this checkout)")
    args = parser.parse_args(argv)
    if args.update_running is not None:
        text = update_running(args.update_running.read_text(encoding="utf-8"))
        with atomic_write(args.update_running, "w", encoding="utf-8") as f:
            f.write(text)
        return 0
    if args.update_doc is not None:
        with atomic_write(args.update_doc, "w", encoding="utf-8") as f:
            f.write(markdown(builtin_only=True))
        return 0
    print(markdown(builtin_only=False), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
