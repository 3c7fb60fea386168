"""The report's Table I from evaluation summaries (`savn eval --json`, `savn reproduce`).

Rows are agents (privileged ones marked), columns are setting (sources x heard / unheard) x
SPL / SR / SNA, in percent, mean ± standard deviation over the summaries of one cell (one per
seed). `PAPER` holds the report's numbers (Table I of paper.txt) so ours can sit beside them.

A per-episode breakdown (`breakdown`) reads the JSONL beside each summary: SR / SPL / SNA by
geodesic-distance bin and by whether the target lies in the start room (rows written by
`savn reproduce` carry `same_room`; plain `savn eval` rows get the distance bins only).
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

METRICS = (("spl", "SPL"), ("success", "SR"), ("sna", "SNA"))
SETTING_ORDER = ("2-heard", "2-unheard", "3-heard", "3-unheard")
AGENT_ORDER = (
    "random-perfect-stop",
    "forward-perfect-stop",
    "avnav-label",
    "disentangler",
    "disentangler-audio",
    "extractor",
    "oracle-audio",
)
LABELS = {
    "random-perfect-stop": "Random w/ perfect stopping",
    "forward-perfect-stop": "Move forward w/ perfect stopping",
    "avnav-label": "AV-Nav + label (Modified Chen and Jain et al.)",
    "disentangler": "Class-conditional latent disentangler",
    "disentangler-audio": "Disentangler on audio features",
    "extractor": "Class-conditional audio extractor",
    "oracle-audio": "Oracle clean target audio",
}

# Table I of the report (percent): agent -> setting -> (SPL, SR, SNA). Transcribed from
# paper.txt; the report's "Modified Chen and Jain et al." is savn's avnav-label.
PAPER = {
    "random-perfect-stop": {s: (5.3, 20.8, 1.8) for s in SETTING_ORDER},
    "forward-perfect-stop": {s: (0.0, 0.0, 0.0) for s in SETTING_ORDER},
    "avnav-label": {
        "2-heard": (7.8, 13.0, 3.1),
        "2-unheard": (4.3, 7.2, 1.7),
        "3-heard": (2.2, 4.6, 0.8),
        "3-unheard": (2.2, 4.0, 0.9),
    },
    "disentangler": {
        "2-heard": (12.8, 22.5, 4.6),
        "2-unheard": (8.8, 15.6, 3.3),
        "3-heard": (6.1, 10.6, 2.5),
        "3-unheard": (4.3, 8.4, 1.7),
    },
    "extractor": {
        "2-heard": (30.5, 53.5, 12.4),
        "2-unheard": (12.7, 23.1, 4.9),
        "3-heard": (26.4, 44.8, 10.3),
        "3-unheard": (6.5, 12.8, 2.2),
    },
}

REQUIRED = ("agent", "episodes", "spl", "success", "sna", "num_sources", "sounds")


class TableError(ValueError):
    """A summary file that cannot be read into the table (names the file and the field)."""


def _is_summary(d) -> bool:
    return isinstance(d, dict) and "agent" in d and "episodes" in d and "spl" in d


def read_summary(path: Path) -> dict:
    """One evaluation summary, checked: every field the table needs, with the file named."""
    try:
        d = json.loads(Path(path).read_text())
    except json.JSONDecodeError as e:
        raise TableError(f"summary {path}: invalid JSON: {e}") from None
    if not isinstance(d, dict):
        raise TableError(f"summary {path}: expected a JSON object")
    return check_summary(d, path)


def _number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def check_summary(d: dict, path) -> dict:
    """A summary dict checked field by field (TableError naming the file and the field), with
    `setting` and `path` added."""
    for k in REQUIRED:
        if k not in d:
            raise TableError(f"summary {path}: missing field `{k}` (not a `savn eval` summary?)")
    for k in ("spl", "success", "sna"):
        if not _number(d[k]) or not 0.0 <= d[k] <= 1.0:
            raise TableError(f"summary {path}: field `{k}`: expected a number in [0, 1]")
    for k in ("num_sources", "episodes"):
        if not _number(d[k]) or not float(d[k]).is_integer() or d[k] < 1:
            raise TableError(
                f"summary {path}: field `{k}`: expected a positive integer, got {d[k]!r}"
            )
    if not isinstance(d["agent"], str):
        raise TableError(f"summary {path}: field `agent`: expected a string")
    split = d["sounds"].get("split") if isinstance(d["sounds"], dict) else None
    if split not in ("heard", "unheard"):
        raise TableError(f"summary {path}: field `sounds.split`: expected heard or unheard")
    d["setting"] = f"{int(d['num_sources'])}-{split}"
    d["path"] = str(path)
    return d


def valid_summary(d) -> bool:
    """Whether `d` is a complete evaluation summary (what `savn reproduce` may count as done)."""
    if not isinstance(d, dict):
        return False
    try:
        check_summary(dict(d), "-")
    except TableError:
        return False
    return True


def collect(paths, skipped: list | None = None) -> list[dict]:
    """Summaries from files and directories (searched recursively for `*.json`). In a
    directory, a JSON file that is not an evaluation summary (an extractor's summary.json),
    is not valid JSON, or is an incomplete summary is skipped, with (path, why) appended to
    `skipped`; a file named explicitly must be a valid summary. One file reached twice is an
    error (it would be averaged twice)."""
    out = []
    seen: dict[str, str] = {}

    def add(f: Path, d: dict) -> None:
        real = str(f.resolve())
        if real in seen:
            raise TableError(
                f"summary {f}: given twice (also as {seen[real]}); it would be averaged twice"
            )
        seen[real] = str(f)
        out.append(d)

    for p in paths:
        p = Path(p)
        if p.is_dir():
            for f in sorted(p.rglob("*.json")):
                if f.name.startswith(".") or f.name.endswith(".key.json"):
                    continue
                try:
                    d = json.loads(f.read_text())
                except (json.JSONDecodeError, UnicodeDecodeError) as e:
                    if skipped is not None:
                        skipped.append((str(f), f"not valid JSON ({e})"))
                    continue
                if not _is_summary(d):
                    if skipped is not None:
                        skipped.append((str(f), "not an evaluation summary"))
                    continue
                try:
                    add(f, check_summary(d, f))
                except TableError as e:
                    if "given twice" in str(e):
                        raise
                    if skipped is not None:
                        skipped.append((str(f), str(e).removeprefix(f"summary {f}: ")))
        elif p.is_file():
            add(p, read_summary(p))
        else:
            raise FileNotFoundError(f"{p}: no such file or directory")
    if not out:
        raise TableError(f"no evaluation summaries under {', '.join(map(str, paths))}")
    return out


def _variant(s: dict) -> tuple:
    """What must agree within one cell besides agent and setting: split, bank, greedy."""
    bank = s["sounds"].get("bank") if isinstance(s.get("sounds"), dict) else None
    return (str(s.get("split", "?")), str(bank), bool(s.get("greedy", False)))


def _member(s: dict) -> tuple:
    """The checkpoint (or baseline seed) a summary evaluates: one member of a cell's mean."""
    if s.get("checkpoint_sha256"):
        return ("checkpoint sha256", s["checkpoint_sha256"])
    if s.get("train_seed") is not None:
        return ("train seed", s["train_seed"], s.get("checkpoint"))
    if s.get("checkpoint"):
        return ("checkpoint", s["checkpoint"])
    if s.get("seed") is not None:
        return ("baseline seed", s["seed"])
    return ("file", s["path"])  # nothing identifies it: its own member


def mean_std(values: list[float]) -> tuple[float, float]:
    """Mean and sample standard deviation (ddof 1; nan for a single value)."""
    n = len(values)
    m = sum(values) / n
    if n < 2:
        return m, float("nan")
    return m, math.sqrt(sum((v - m) ** 2 for v in values) / (n - 1))


def aggregate(summaries: list[dict]) -> dict:
    """{agent: {setting: {metric: (mean %, std %, n), "episodes": ..., "privileged": ...}}}."""
    variants: dict = {}
    for s in summaries:
        variants.setdefault(s["agent"], set()).add(_variant(s))
    cells: dict = {}
    members: dict = {}
    for s in summaries:
        row = s["agent"]
        if len(variants[row]) > 1:  # one row per split / bank / greedy of the agent
            split, bank, greedy = _variant(s)
            row = f"{row} [{split}, {bank}, {'greedy' if greedy else 'sampled'}]"
        key = (row, s["setting"], _member(s))
        if key in members:
            raise TableError(
                f"summaries {members[key]} and {s['path']}: one {key[2][0]} "
                f"({key[2][1]}) of {row} / {s['setting']} twice; a cell averages one summary "
                "per checkpoint (seed), so pass one of them"
            )
        members[key] = s["path"]
        cells.setdefault(row, {}).setdefault(s["setting"], []).append(s)
    out: dict = {}
    for agent, by_setting in cells.items():
        out[agent] = {}
        for setting, group in by_setting.items():
            cell = {}
            for key, _ in METRICS:
                m, sd = mean_std([100.0 * g[key] for g in group])
                cell[key] = (m, sd, len(group))
            cell["episodes"] = sorted({int(g["episodes"]) for g in group})
            cell["splits"] = sorted({str(g.get("split", "?")) for g in group})
            cell["privileged"] = any(bool(g.get("privileged", False)) for g in group)
            cell["files"] = [g["path"] for g in group]
            out[agent][setting] = cell
    return out


def _order(keys, order) -> list:
    known = [k for k in order if k in keys]
    return known + sorted(k for k in keys if k not in order)


def _fmt(m: float, sd: float) -> str:
    return f"{m:.1f}" if math.isnan(sd) else f"{m:.1f} ± {sd:.1f}"


def table_rows(agg: dict, paper: bool = False):
    """(settings, rows): each row (agent, privileged, {setting: {metric: text}})."""
    settings = _order({s for a in agg.values() for s in a}, SETTING_ORDER)
    rows = []
    for agent in _order(agg.keys(), AGENT_ORDER):
        priv = any(c["privileged"] for c in agg[agent].values())
        cells = {}
        for s in settings:
            c = agg[agent].get(s)
            cells[s] = {}
            for i, (key, _) in enumerate(METRICS):
                txt = "–" if c is None else _fmt(*c[key][:2])
                if paper:
                    ref = PAPER.get(agent, {}).get(s)
                    txt += f" ({ref[i]:.1f})" if ref else " (–)"
                cells[s][key] = txt
        rows.append((agent, priv, cells))
    return settings, rows


def markdown(agg: dict, paper: bool = False) -> str:
    settings, rows = table_rows(agg, paper)
    head = ["agent", "seeds"] + [f"{s} {name}" for s in settings for _, name in METRICS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for agent, priv, cells in rows:
        seeds = sorted({agg[agent][s]["spl"][2] for s in settings if s in agg[agent]})
        label = f"{agent}{' †' if priv else ''}"
        vals = [cells[s][k] for s in settings for k, _ in METRICS]
        lines.append("| " + " | ".join([label, "/".join(map(str, seeds)), *vals]) + " |")
    eps = sorted({e for a in agg.values() for c in a.values() for e in c["episodes"]})
    splits = sorted({x for a in agg.values() for c in a.values() for x in c["splits"]})
    notes = [
        "",
        "Percent, mean ± std over seeds (sample std, one summary per seed; a lone seed shows "
        f"its value). Evaluated on split {'/'.join(splits)}, {'/'.join(map(str, eps))} "
        "episodes. † privileged: reads the ground-truth target location "
        "(perfect stopping or clean target audio).",
    ]
    if len(eps) > 1:
        notes.append("Warning: the cells were evaluated on different numbers of episodes.")
    if paper:
        notes.append(
            "In parentheses: the report's Table I (Replica, SoundSpaces; its max std < 0.4)."
        )
    return "\n".join(lines + notes) + "\n"


# The report's protocol (paper.txt, "Experiments"), what `differences` compares against.
REPORT = {
    "scenes": "Replica's scanned scenes in SoundSpaces, 9 / 4 / 5 train / val / test",
    "sounds": "ESC-50, 10 indoor classes, 387 one-second clips",
    "split": "test",
    "episodes": 1000,
    "max_steps": 500,
    # Its text states no frame budget; configs/report.yaml plans this many per run.
    "frames": 30_000_000,
}


def _env_of(s: dict) -> dict:
    """The env section a summary records (`env` of `savn reproduce` / `savn eval`, or the
    `settings.env` of an older `savn eval`); {} when it records none."""
    env = s.get("env")
    if not isinstance(env, dict):
        env = (s.get("settings") or {}).get("env") if isinstance(s.get("settings"), dict) else None
    return env if isinstance(env, dict) else {}


def _scenes_text(sc) -> str:
    if not isinstance(sc, dict):
        return "the core's default procedural scenes"
    counts = "/".join(str(sc.get(k, "?")) for k in ("train", "val", "test"))
    kinds = sc.get("kinds")
    kinds = f", kinds {', '.join(map(str, kinds))}" if kinds else ""
    return f"{sc.get('name', 'procedural')} (seed {sc.get('seed', 0)}; {counts} scenes{kinds})"


def differences(summaries: list[dict]) -> list[str]:
    """What the summaries' recorded settings differ in from the report's protocol (`REPORT`):
    scenes, sounds, training budget, evaluation split / episodes / step limit; one line each,
    naming the values recorded (several where the summaries disagree)."""

    def values(f) -> list[str]:
        out: list[str] = []
        for s in summaries:
            v = f(s)
            if v is not None and v not in out:
                out.append(v)
        return out

    lines = []
    scenes = values(lambda s: _scenes_text(_env_of(s).get("scenes")))
    lines.append(f"scenes: {'; '.join(scenes)}; the report: {REPORT['scenes']}")
    banks = values(
        lambda s: str(s["sounds"].get("bank")) if isinstance(s["sounds"], dict) else None
    )
    if banks != ["esc50"]:
        named = [b + (" (savn's embedded synthetic bank)" if b == "synth" else "") for b in banks]
        lines.append(f"sounds: {', '.join(named)}; the report: {REPORT['sounds']}")
    budgets = {}
    for s in summaries:
        if s.get("train_frames") is not None:
            budgets.setdefault(s["agent"], set()).add(int(s["train_frames"]))
    if budgets:
        text = ", ".join(
            f"{a} {'/'.join(f'{f:,}' for f in sorted(v))}" for a, v in sorted(budgets.items())
        )
        lines.append(
            f"budget: {text} training frames; the report states none (configs/report.yaml "
            f"plans {REPORT['frames']:,} per run)"
        )
    elif any(not s.get("privileged", False) for s in summaries):
        lines.append(
            "budget: no summary records its training frames (summaries of `savn reproduce`, "
            "or of `savn eval` since it records them, do)"
        )
    evals = values(lambda s: f"{s.get('split', '?')} split, {int(s['episodes'])} episodes")
    want = f"{REPORT['split']} split, {REPORT['episodes']} episodes"
    if evals != [want]:
        lines.append(f"evaluation: {'; '.join(evals)}; the report: {want}")
    steps = values(
        lambda s: str(_env_of(s).get("max_steps")) if _env_of(s).get("max_steps") else None
    )
    if steps and steps != [str(REPORT["max_steps"])]:
        lines.append(f"step limit: {', '.join(steps)}; the report: {REPORT['max_steps']}")
    return lines


def differences_markdown(summaries: list[dict]) -> str:
    """`differences` as the paragraph `savn table --paper` prints above the table."""
    head = (
        "What differs from the report (so the numbers in parentheses are not a like-for-like "
        "comparison):"
    )
    return "\n".join([head, *(f"- {x}" for x in differences(summaries))]) + "\n\n"


def csv_text(agg: dict, paper: bool = False) -> str:
    settings = _order({s for a in agg.values() for s in a}, SETTING_ORDER)
    head = ["agent", "privileged"]
    for s in settings:
        for _key, name in METRICS:
            head += [f"{s}/{name}", f"{s}/{name}_std"]
            if paper:
                head.append(f"{s}/{name}_paper")
        head.append(f"{s}/seeds")
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(head)
    for agent in _order(agg.keys(), AGENT_ORDER):
        priv = any(c["privileged"] for c in agg[agent].values())
        row: list = [agent, int(priv)]
        for s in settings:
            c = agg[agent].get(s)
            for i, (key, _) in enumerate(METRICS):
                if c is None:
                    row += ["", ""]
                else:
                    m, sd, _n = c[key]
                    row += [f"{m:.4f}", "" if math.isnan(sd) else f"{sd:.4f}"]
                if paper:
                    ref = PAPER.get(agent, {}).get(s)
                    row.append(f"{ref[i]:.1f}" if ref else "")
            row.append(c["spl"][2] if c else 0)
        w.writerow(row)
    return buf.getvalue()


# ---------- per-episode breakdown ----------

DISTANCE_BINS = (0.0, 3.0, 6.0, 9.0, float("inf"))


def _bin_name(lo: float, hi: float) -> str:
    return f"{lo:g}-{hi:g} m" if math.isfinite(hi) else f">= {lo:g} m"


def read_rows(summary: dict) -> list[dict]:
    """The per-episode JSONL rows beside a summary (`x.json` -> `x.jsonl`)."""
    p = Path(summary["path"]).with_suffix(".jsonl")
    if not p.is_file():
        raise FileNotFoundError(f"summary {summary['path']}: no per-episode file {p}")
    rows = []
    for i, line in enumerate(p.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError as e:
            raise TableError(f"{p}, line {i}: invalid JSON: {e}") from None
    return rows


def breakdown(summaries: list[dict], bins=DISTANCE_BINS) -> list[dict]:
    """Rows (agent, setting, group, episodes, SR / SPL / SNA in percent) over every episode of
    every seed of a cell, grouped by geodesic-distance bin and by start room."""
    cells: dict = {}
    for s in summaries:
        cells.setdefault((s["agent"], s["setting"]), []).extend(read_rows(s))
    out = []
    for (agent, setting), rows in cells.items():
        groups: dict[str, list] = {}
        for r in rows:
            d = float(r["geodesic_distance"])
            for lo, hi in zip(bins[:-1], bins[1:], strict=True):
                if lo <= d < hi:
                    groups.setdefault(f"distance {_bin_name(lo, hi)}", []).append(r)
            if "same_room" in r:
                key = "target in start room" if r["same_room"] else "target in another room"
                groups.setdefault(key, []).append(r)
        for g, rs in groups.items():
            rec = {"agent": agent, "setting": setting, "group": g, "episodes": len(rs)}
            for key, name in METRICS:
                rec[name] = 100.0 * sum(float(r[key]) for r in rs) / len(rs)
            out.append(rec)

    def key(r):
        a = AGENT_ORDER.index(r["agent"]) if r["agent"] in AGENT_ORDER else 99
        s = SETTING_ORDER.index(r["setting"]) if r["setting"] in SETTING_ORDER else 99
        return (s, a, not r["group"].startswith("distance"), r["group"])

    return sorted(out, key=key)


def breakdown_markdown(rows: list[dict]) -> str:
    lines = [
        "| setting | agent | group | episodes | SPL | SR | SNA |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['setting']} | {r['agent']} | {r['group']} | {r['episodes']} | "
            f"{r['SPL']:.1f} | {r['SR']:.1f} | {r['SNA']:.1f} |"
        )
    return "\n".join(lines) + "\n"
