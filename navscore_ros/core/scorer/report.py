"""``navscore report RUN_DIR``: one static HTML page of an experiment run, to browse from disk.

The page (``RUN_DIR/report/index.html``, no server, no web framework: the data is embedded and a few lines
of plain JavaScript filter and sort it) holds

- the run's ``tables.md`` and its figures;
- one row per evaluated window and deployment (planner, set, variant, seed; fold 0's scorers for the
  procedural sets of a run with folds), read from the run's per-window CSVs (``RUN_DIR/eval``): log, token,
  realised EPDMS of the own pick, the scorer's pick and best-of-N, and the sub-scores the scorer's pick
  fails (a discrete sub-score below 1; EP, a progress ratio, is not counted). Filters: set, planner, log,
  variant, seed, failing sub-score; every column sorts;
- per window, a bird's-eye figure (``render.render_window``) of the own pick, the figure scorer's pick and
  best-of-N, the candidates coloured by the scorer's composed (predicted) EPDMS and by the true EPDMS. The
  figure scorer is the planner's default deployment (else the design scorer), first seed; with folds the
  real windows are drawn with the scorer of the fold that held their log out.
"""

from __future__ import annotations

import csv
import html
import json
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

FAILING = ("NC", "DAC", "DDC", "TLC", "TTC", "LK", "HC", "EC")  # below 1 = failing; EP is a ratio
COLUMNS = ("planner", "set", "variant", "seed", "log", "token", "own", "scorer", "best", "delta", "failing")


@dataclass(frozen=True)
class EvalFile:
    """What a per-window CSV's name says: ``<planner>_<variant>_s<seed>_<set>[_f<fold>].csv``."""

    planner: str
    variant: str
    seed: int
    set: str
    fold: int | None
    path: Path


def eval_files(run: Path, planners, sets) -> list[EvalFile]:
    """The run's per-window CSVs, named by planner / variant / seed / set / fold (unknown names skipped)."""
    out = []
    for path in sorted((run / "eval").glob("*.csv")):
        for planner in planners:
            for s in sets:
                m = re.fullmatch(rf"{re.escape(planner)}_(.+)_s(\d+)_{re.escape(s)}(?:_f(\d+))?", path.stem)
                if m:
                    out.append(EvalFile(planner, m[1], int(m[2]), s, None if m[3] is None else int(m[3]), path))
    return out


def window_rows(files: list[EvalFile]) -> list[list]:
    """One row (:data:`COLUMNS`) per window of each CSV; of per-fold CSVs only fold 0's."""
    rows = []
    for f in files:
        if f.fold not in (None, 0):
            continue
        with f.path.open() as fh:
            for r in csv.DictReader(fh):
                val = {k: _num(r.get(k)) for k in ("own_epdms", "scorer_epdms", "best_epdms")}
                failing = [k for k in FAILING if _num(r.get(f"scorer_{k}")) < 1.0]
                rows.append([f.planner, f.set, f.variant, f.seed, r["log"], r["token"], val["own_epdms"],
                             val["scorer_epdms"], val["best_epdms"],
                             round(val["scorer_epdms"] - val["own_epdms"], 6), " ".join(failing)])
    return rows


def _num(x) -> float:
    try:
        return float(x)
    except (TypeError, ValueError):
        return float("nan")  # an undefined component (EC of a log's first window) never counts as failing


# ------------------------------------------------------------------------------------------ figures

def figure_deployment(pr: dict) -> tuple[str, int, float] | None:
    """(variant, seed, switch margin) drawn in the figures: the default, else design, else the first run."""
    d = pr.get("default") or {}
    runs = pr["runs"]
    if d.get("variant"):
        return d["variant"], next(r["seed"] for r in runs.values() if r["variant"] == d["variant"]), d["switch_margin"]
    for r in runs.values():
        if r["variant"] == "design":
            return "design", r["seed"], 0.0
    r = next(iter(runs.values()), None)
    return None if r is None else (r["variant"], r["seed"], 0.0)


def _deployed(pr: dict, run: Path, planner: str, set_name: str, real: str | None, variant: str, seed: int,
              margin: float):
    """(pools of the set, its evaluation with the figure scorer): the real set's windows by their fold's scorer."""
    from navscore_ros.core.scorer.dataset import load_dataset
    from navscore_ros.core.scorer.evaluate import evaluate, fold_rows, merge_out_of_fold, scorer_predictions
    from navscore_ros.core.scorer.experiment import VARIANTS
    from navscore_ros.core.scorer.model import load_scorer

    r = pr["runs"][f"{variant}/s{seed}"]
    ckpts = r.get("checkpoints") or [r["checkpoint"]]
    data = load_dataset(run / "datasets" / f"{planner}_{set_name}").select_sources(())
    if set_name == real:  # as the experiment pooled them: each window by the scorer of the fold holding its log out
        rows = [fold_rows(data.log_name, fold["test"]) for fold in pr["folds"]]
        pred = merge_out_of_fold(data, ((r, scorer_predictions(load_scorer(_local(ckpt, run))[0], data.subset(r)))
                                        for r, ckpt in zip(rows, ckpts, strict=True)))
    else:
        pred = scorer_predictions(load_scorer(_local(ckpts[0], run))[0], data)
    return data, evaluate(data, pred, r.get("composition", "epdms"), VARIANTS[variant].exact, margin)


def _local(ckpt: str, run: Path) -> Path:
    """A checkpoint path recorded by the run, found in this run directory (the run may have moved)."""
    p = Path(ckpt)
    return p if p.is_file() else run / "scorers" / p.name


@dataclass(frozen=True)
class FigureTask:
    scene: object
    trajs: np.ndarray
    predicted: np.ndarray
    true: np.ndarray
    picks: tuple[int, int, int]  # own, scorer, best-of-N
    title: str
    out: str


def draw_figure(task: FigureTask) -> str:
    from navscore_ros.core.render import render_window

    own, scorer, best = task.picks
    render_window(task.scene, task.trajs, [(task.predicted, "predicted EPDMS (scorer)"), (task.true, "true EPDMS")],
                  [(best, "best-of-N", "#2ca02c"), (own, "own pick", "#9467bd"), (scorer, "scorer pick", "#e377c2")],
                  task.out, title=task.title)
    return task.out


def window_figures(run: Path, results: dict, out: Path, workers: int = 1, log=print) -> dict[str, str]:
    """Draw every window's figure (existing files are kept); returns {"planner|set|token": relative path}."""
    from navscore_ros.core.data.bags import read_scenes
    from navscore_ros.core.scorer.executors import LocalExecutor
    from navscore_ros.foundation.paths import repo_path

    cfg = results["config"]
    real = (cfg.get("folds") or {}).get("name")
    bags = {name: [repo_path(p)] for name, p in cfg["tests"].items()}
    if real:
        bags[real] = [repo_path(b) for b in cfg["folds"]["bags"]]
    scenes: dict[str, dict] = {}
    links, tasks = {}, []
    for planner, pr in results["planners"].items():
        chosen = figure_deployment(pr)
        if chosen is None:
            continue
        variant, seed, margin = chosen
        for set_name, paths in bags.items():
            if not (run / "datasets" / f"{planner}_{set_name}").is_dir():
                continue
            data, ev = _deployed(pr, run, planner, set_name, real, variant, seed, margin)
            if set_name not in scenes:
                scenes[set_name] = {s.token: s for p in paths for s in read_scenes(p, skip_bad=True)}
            for s, token in enumerate(data.token.tolist()):
                rel = f"figures/{planner}/{set_name}/{token}.png"
                links[f"{planner}|{set_name}|{token}"] = rel
                if (out / rel).is_file() or token not in scenes[set_name]:
                    continue
                picks = (int(ev.own.picks[s]), int(ev.scorer.picks[s]), int(ev.best.picks[s]))
                title = (f"{planner} {set_name} {token}: own {ev.own.epdms[s]:.2f}, {variant} s{seed} "
                         f"{ev.scorer.epdms[s]:.2f}, best-of-N {ev.best.epdms[s]:.2f}")
                tasks.append(FigureTask(scenes[set_name][token], data.pool_traj[s], ev.composed[s],
                                        data.pool_epdms[s], picks, title, str(out / rel)))
    if tasks:
        log(f"report: drawing {len(tasks)} window figures, {workers} at a time")
        for _ in LocalExecutor(workers).map_unordered(draw_figure, tasks):
            pass
    return links


# ------------------------------------------------------------------------------------------ the page

def _notices(cfg: dict) -> list[str]:
    """The NOTICE files of the run's scene bags (e.g. nuScenes terms): the page shows what it derives from."""
    from navscore_ros.foundation.paths import repo_path

    bags = [*cfg["tests"].values(), *((cfg.get("folds") or {}).get("bags") or [])]
    out = []
    for b in dict.fromkeys(bags):
        notice = repo_path(b) / "NOTICE"
        if notice.is_file():
            out.append(f"{b}/NOTICE:\n{notice.read_text()}")
    return out


def write_report(run: str | Path, out: str | Path | None = None, figures: bool = True, workers: int = 1,
                 log=print) -> Path:
    """Write ``out`` (default ``RUN_DIR/report``)/index.html for the run in ``run``; returns its path."""
    import markdown

    run = Path(run)
    res_path = run / "results.json"
    if not res_path.is_file():
        raise FileNotFoundError(f"{run} holds no results.json: not a finished experiment run")
    results = json.loads(res_path.read_text())
    cfg = results["config"]
    out = Path(out) if out is not None else run / "report"
    out.mkdir(parents=True, exist_ok=True)
    real = (cfg.get("folds") or {}).get("name")
    sets = [*cfg["tests"], *([real] if real else [])]
    rows = window_rows(eval_files(run, cfg["planners"], sets))
    links = window_figures(run, results, out, workers, log) if figures else {}
    tables = (run / "tables.md").read_text() if (run / "tables.md").is_file() else ""
    figs = sorted(p.name for p in run.glob("fig_*.png"))
    notices = _notices(cfg)
    page = PAGE.format(
        title=html.escape(f"navscore experiment {results.get('experiment', run.name)}"),
        tables=markdown.markdown(tables, extensions=["tables"]),
        figures="".join(f'<figure><img src="{html.escape(os.path.relpath(run / f, out))}" alt="{html.escape(f)}"><figcaption>'
                        f'{html.escape(f)}</figcaption></figure>' for f in figs),
        notices="".join(f"<pre>{html.escape(n)}</pre>" for n in notices),
        data=json.dumps({"columns": COLUMNS, "rows": rows, "figures": links, "failing": FAILING,
                         "figure_scorer": {p: "{} seed {}, switch margin {:g}".format(*d) for p, pr in
                                           results["planners"].items() if (d := figure_deployment(pr))}},
                        allow_nan=False, default=str).replace("</", "<\\/"),
    )
    (out / "index.html").write_text(page)
    log(f"report: {out / 'index.html'} ({len(rows)} window rows, {len(links)} figures)")
    return out / "index.html"


PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<style>
body {{ font-family: sans-serif; margin: 1.5em; color: #222; }}
table {{ border-collapse: collapse; font-size: 13px; margin-bottom: 1em; }}
th, td {{ border: 1px solid #ccc; padding: 2px 6px; text-align: right; }}
th {{ background: #f0f0f0; cursor: pointer; }}
td:first-child, th:first-child {{ text-align: left; }}
#windows tbody tr:hover {{ background: #eef4ff; cursor: pointer; }}
#windows tr.worse td.delta {{ color: #b00; }} #windows tr.better td.delta {{ color: #070; }}
figure {{ display: inline-block; margin: 0 1em 1em 0; }} figure img {{ max-width: 48vw; }}
#controls label {{ margin-right: 1em; }} #figure img {{ max-width: 95vw; }}
</style></head>
<body>
<h1>{title}</h1>
<p>Opened from disk: every number below is embedded in this page. Sections: <a href="#tables">tables</a>,
<a href="#figs">figures</a>, <a href="#per-window">per-window rows</a>.</p>
<section id="tables">{tables}</section>
<section id="figs"><h2>Figures</h2>{figures}</section>
<section id="per-window"><h2>Per-window rows</h2>
<p>One row per window and deployment (scores in [0, 1]; delta = scorer - own pick; failing: the discrete
sub-scores below 1 at the scorer's pick). Click a column to sort, a row to see its window.</p>
<div id="controls">
<label>set <select id="f-set"></select></label>
<label>planner <select id="f-planner"></select></label>
<label>log <select id="f-log"></select></label>
<label>variant <select id="f-variant"></select></label>
<label>seed <select id="f-seed"></select></label>
<label>failing <select id="f-failing"></select></label>
<span id="count"></span>
</div>
<table id="windows"><thead><tr></tr></thead><tbody></tbody></table>
<div id="figure"></div>
</section>
<section id="notices">{notices}</section>
<script id="data" type="application/json">{data}</script>
<script>
"use strict";
const DATA = JSON.parse(document.getElementById("data").textContent);
const COL = Object.fromEntries(DATA.columns.map((c, i) => [c, i]));
const FILTERS = ["set", "planner", "log", "variant", "seed"];
const SHOWN = 400;
let sortKey = null, sortDir = 1;
function options(id, values) {{
  const sel = document.getElementById(id);
  for (const v of ["(all)", ...values]) {{ const o = document.createElement("option"); o.value = o.textContent = v; sel.appendChild(o); }}
  sel.addEventListener("change", render);
}}
for (const f of FILTERS) options("f-" + f, [...new Set(DATA.rows.map(r => String(r[COL[f]])))].sort());
options("f-failing", ["(none)", ...DATA.failing]);
const head = document.querySelector("#windows thead tr");
for (const c of DATA.columns) {{
  const th = document.createElement("th"); th.textContent = c;
  th.addEventListener("click", () => {{ sortDir = sortKey === c ? -sortDir : 1; sortKey = c; render(); }});
  head.appendChild(th);
}}
function selected() {{
  const rows = DATA.rows.filter(r => FILTERS.every(f => {{
    const v = document.getElementById("f-" + f).value; return v === "(all)" || String(r[COL[f]]) === v; }}));
  const fail = document.getElementById("f-failing").value;
  const kept = fail === "(all)" ? rows : fail === "(none)" ? rows.filter(r => r[COL.failing] === "")
    : rows.filter(r => r[COL.failing].split(" ").includes(fail));
  if (sortKey !== null) {{
    const i = COL[sortKey];
    kept.sort((a, b) => (a[i] < b[i] ? -1 : a[i] > b[i] ? 1 : 0) * sortDir);
  }}
  return kept;
}}
function fmt(v) {{ return typeof v === "number" ? (Number.isInteger(v) ? String(v) : v.toFixed(3)) : v; }}
function render() {{
  const rows = selected();
  const body = document.querySelector("#windows tbody");
  body.replaceChildren();
  for (const r of rows.slice(0, SHOWN)) {{
    const tr = document.createElement("tr");
    tr.className = r[COL.delta] < 0 ? "worse" : r[COL.delta] > 0 ? "better" : "";
    for (const c of DATA.columns) {{
      const td = document.createElement("td"); td.textContent = fmt(r[COL[c]]); td.className = c; tr.appendChild(td);
    }}
    tr.addEventListener("click", () => show(r));
    body.appendChild(tr);
  }}
  document.getElementById("count").textContent =
    rows.length + " of " + DATA.rows.length + " rows" + (rows.length > SHOWN ? " (first " + SHOWN + " shown)" : "");
}}
function show(r) {{
  const key = r[COL.planner] + "|" + r[COL.set] + "|" + r[COL.token];
  const box = document.getElementById("figure");
  box.replaceChildren();
  const h = document.createElement("h3");
  h.textContent = r[COL.planner] + " " + r[COL.set] + " " + r[COL.token] + ": figure drawn with " +
    (DATA.figure_scorer[r[COL.planner]] || "-") + " (picks and predicted EPDMS of that deployment)";
  box.appendChild(h);
  if (DATA.figures[key]) {{ const img = document.createElement("img"); img.src = DATA.figures[key]; img.alt = key; box.appendChild(img); }}
  else {{ const p = document.createElement("p"); p.textContent = "no figure for this window"; box.appendChild(p); }}
}}
render();
</script>
</body></html>
"""
