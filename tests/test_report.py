"""The result report on fake run directories (no training involved)."""

from __future__ import annotations

import csv
import doctest
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from torchrl_gofar.reports import paper as paper_results
from torchrl_gofar.reports import tables as report_tables
from torchrl_gofar.reports.plots import plot_learning_curves
from torchrl_gofar.reports.report import build_report
from torchrl_gofar.reports.runs import find_runs
from torchrl_gofar.reports.tables import format_markdown, main_comparison, rank_values, summarize

REPO = Path(__file__).resolve().parents[1]
METRICS = ("discounted_return", "final_distance", "success_rate")
HEADER = [
    "update",
    "wall_time_s",
    "episodes",
    "discounted_return",
    "discounted_return_std",
    "final_distance",
    "final_distance_std",
    "success_rate",
    "success_rate_std",
]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

# final metrics per seed (seeds 0, 1, 2); AM has no FetchPush run, and
# FetchPush / WGCSL seed 2 is unfinished (UNFINISHED_LAST is its last eval row)
FINAL = {
    ("FetchReach", "gofar"): {
        "discounted_return": [28.0, 29.0, 27.5],
        "final_distance": [0.010, 0.012, 0.011],
        "success_rate": [1.0, 1.0, 1.0],
    },
    ("FetchReach", "wgcsl"): {
        "discounted_return": [20.0, 22.0, 21.0],
        "final_distance": [0.020, 0.018, 0.022],
        "success_rate": [1.0, 1.0, 1.0],
    },
    ("FetchReach", "am"): {
        "discounted_return": [30.0, 30.5, 29.5],
        "final_distance": [0.005, 0.006, 0.007],
        "success_rate": [0.9, 1.0, 0.95],
    },
    ("FetchPush", "gofar"): {
        "discounted_return": [18.0, 19.0, 17.0],
        "final_distance": [0.030, 0.035, 0.040],
        "success_rate": [0.9, 0.8, 0.85],
    },
    ("FetchPush", "wgcsl"): {
        "discounted_return": [14.0, 15.0],
        "final_distance": [0.05, 0.04],
        "success_rate": [0.7, 0.8],
    },
}
UNFINISHED_LAST = {"discounted_return": 16.0, "final_distance": 0.06, "success_rate": 0.6}
SHA = {"FetchReach": "a" * 64, "FetchPush": "b" * 64}


def write_run(
    root, task, algorithm, seed, final, evals, *, updates=100, sha=None, where=None, **config_keys
):
    """A run directory as the training recipe writes it; ``final=None``: unfinished.

    ``config_keys``: more ``config.yaml`` keys; ``algorithm_<key>`` ones go to
    its ``algorithm`` section (``algorithm_divergence="kl"``).
    """
    run = root / (where or f"{task}/{algorithm}/seed{seed}")
    run.mkdir(parents=True)
    config = {
        "algorithm": {"name": algorithm, "lr_actor": 5e-4},
        "task": {"name": task, "gamma": 0.98},
        "seed": seed,
        "updates": updates,
        "run_dir": str(run),  # differs between any two runs: never part of a label
    }
    for key, value in config_keys.items():
        if key.startswith("algorithm_"):
            config["algorithm"][key.removeprefix("algorithm_")] = value
        else:
            config[key] = value
    (run / "config.yaml").write_text(yaml.safe_dump(config))
    with (run / "eval.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(HEADER)
        for update, values in evals:
            row = {"update": update, "wall_time_s": update / 10, "episodes": 10}
            row.update({m: values[m] for m in METRICS})
            row.update({f"{m}_std": 0.1 for m in METRICS})
            writer.writerow([row[c] for c in HEADER])
    if final is not None:
        metrics = {**final, **{f"{m}_std": 0.1 for m in METRICS}}
        data = {
            "task": task,
            "algorithm": algorithm,
            "seed": seed,
            "updates": updates,
            "episodes": 100,
            "wall_time_s": 12.5,
            "dataset": {
                "path": f"datasets/{task}",
                "sha256": sha or SHA[task],
                "transitions": 1000,
            },
            "metrics": metrics,
        }
        (run / "final.json").write_text(json.dumps(data))
    return run


def finished_evals(final):
    # three evaluations climbing to the final values
    return [(u, {m: v * (0.5 + u / 200) for m, v in final.items()}) for u in (0, 50, 100)]


@pytest.fixture
def runs_root(tmp_path):
    root = tmp_path / "runs"
    for (task, algorithm), metrics in FINAL.items():
        for seed in range(len(metrics["discounted_return"])):
            final = {m: metrics[m][seed] for m in METRICS}
            write_run(root, task, algorithm, seed, final, finished_evals(final))
    half = {m: v / 2 for m, v in UNFINISHED_LAST.items()}
    write_run(root, "FetchPush", "wgcsl", 2, None, [(0, half), (50, UNFINISHED_LAST)])
    return root


def section(markdown: str, title: str) -> str:
    start = markdown.index(f"## {title}")
    end = markdown.find("\n## ", start + 1)
    return markdown[start : end if end >= 0 else None]


def star(best: np.ndarray, second: np.ndarray) -> str:
    """The report's star, computed independently with SciPy's Welch test on the seed values."""
    stats = pytest.importorskip("scipy.stats")
    return " ⋆" if stats.ttest_ind(best, second, equal_var=False).pvalue < 0.05 else ""


def tables(text: str) -> list[dict[str, list[str]]]:
    """Markdown tables in ``text`` as ``{first cell: [other cells]}`` (header under "Task")."""
    out, current = [], None
    for line in text.splitlines():
        if not line.startswith("|"):
            current = None
            continue
        cells = [c.strip() for c in line.strip("|").split("|")]
        if cells[0].startswith("---"):
            continue
        if current is None:
            current = {}
            out.append(current)
        current[cells[0]] = cells[1:]
    return out


def cell(mean, std, n, decimals):
    return f"{mean:.{decimals}f} ± {std:.{decimals}f} ({n})"


# ---------------------------------------------------------------------------


def test_docstring_examples():
    from torchrl_gofar.reports import embed, runs

    for module in (runs, report_tables, paper_results, embed):
        result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
        assert result.attempted > 0 and result.failed == 0


def test_rank_values_ties_and_direction():
    assert rank_values([1.0, 3.0, 2.0], higher_is_better=True) == [3.0, 1.0, 2.0]
    assert rank_values([1.0, 3.0, 2.0], higher_is_better=False) == [1.0, 3.0, 2.0]
    # equal within 1e-12 is a tie (0.1 + 0.2 != 0.3 in floating point)
    assert rank_values([0.1 + 0.2, 0.3, 0.0], higher_is_better=True) == [1.5, 1.5, 3.0]
    assert rank_values([5.0, 5.0, 5.0], higher_is_better=True) == [2.0, 2.0, 2.0]


def test_find_runs_and_summary_numbers(runs_root):
    runs = find_runs(runs_root)
    assert len(runs) == 15
    assert [r.name for r in runs if not r.finished] == [str(Path("FetchPush/wgcsl/seed2"))]
    summary = summarize(runs)
    assert summary.tasks == ("FetchReach", "FetchPush")
    assert summary.algorithms == ("gofar", "wgcsl", "am")
    assert ("FetchPush", "am") not in summary.cells
    for (task, algorithm), metrics in FINAL.items():
        for m in METRICS:
            values = np.array(metrics[m])
            stats = summary.cells[(task, algorithm)][m]
            assert stats.mean == pytest.approx(values.mean(), abs=1e-12)
            assert stats.std == pytest.approx(values.std(ddof=1), abs=1e-12)
            assert stats.n == len(values)
            assert stats.seeds == tuple(range(len(values)))
    assert any("unfinished" in w and "seed2" in w for w in summary.warnings)


def test_single_seed_std_is_zero(tmp_path):
    final = {"discounted_return": 3.0, "final_distance": 0.1, "success_rate": 0.5}
    write_run(tmp_path, "FetchSlide", "gofar", 0, final, finished_evals(final), sha="c" * 64)
    stats = summarize(find_runs(tmp_path)).cells[("FetchSlide", "gofar")]["discounted_return"]
    assert (stats.mean, stats.std, stats.n) == (3.0, 0.0, 1)


def test_nan_cell_is_never_best(tmp_path):
    for algorithm, distance in (("gofar", float("nan")), ("gcsl", 0.2)):
        final = {"discounted_return": 1.0, "final_distance": distance, "success_rate": 0.5}
        write_run(tmp_path, "FetchSlide", algorithm, 0, final, [], sha="c" * 64)
    md = format_markdown(summarize(find_runs(tmp_path)), paper=False)
    dist = tables(section(md, "Final distance"))[0]
    assert dist["FetchSlide"] == ["nan (1 seed)", "**0.200 (1 seed)**"]
    assert dist["Average rank"] == ["—", "**1.00**"]


def test_markdown_tables_bold_missing_and_ranks(runs_root):
    md = format_markdown(summarize(find_runs(runs_root)), paper=False)
    assert "Paper (" not in md
    assert "unfinished" in md and "FetchPush/wgcsl/seed2" in md

    ret = tables(section(md, "Discounted return"))
    assert len(ret) == 1
    ours = ret[0]
    assert ours["Task"] == ["GoFAR", "WGCSL", "AM"]
    am = np.array(FINAL[("FetchReach", "am")]["discounted_return"])
    gofar = np.array(FINAL[("FetchReach", "gofar")]["discounted_return"])
    # AM is best on FetchReach; starred when Welch's test puts it above the second best (GoFAR)
    assert ours["FetchReach"][2] == f"**{cell(am.mean(), am.std(ddof=1), 3, 2)}{star(am, gofar)}**"
    assert ours["FetchReach"][0] == cell(gofar.mean(), gofar.std(ddof=1), 3, 2)
    assert ours["FetchPush"][2] == "—"
    assert ours["FetchPush"][0].startswith("**")  # 18.0 > 14.5
    assert ours["FetchPush"][1] == "14.50 ± 0.71 (2)"  # the unfinished seed is left out
    # FetchReach: AM 1, GoFAR 2, WGCSL 3; FetchPush: GoFAR 1, WGCSL 2
    assert ours["Average rank"] == ["1.50", "2.50", "**1.00**"]

    # distance: lower is better, so AM (0.006) is bold on FetchReach
    dist = tables(section(md, "Final distance"))[0]
    am = np.array(FINAL[("FetchReach", "am")]["final_distance"])
    second = np.array(FINAL[("FetchReach", "gofar")]["final_distance"])
    assert dist["FetchReach"][2] == f"**{cell(am.mean(), am.std(ddof=1), 3, 3)}{star(am, second)}**"
    assert not dist["FetchReach"][0].startswith("**")
    assert dist["Average rank"] == ["1.50", "2.50", "**1.00**"]

    # success: GoFAR and WGCSL tie at 1.0 on FetchReach, both bold, ranks 1.5 each
    succ = tables(section(md, "Success rate"))[0]
    assert succ["FetchReach"][:2] == ["**1.00 ± 0.00 (3)**"] * 2
    assert succ["FetchReach"][2] == "0.95 ± 0.05 (3)"
    assert succ["Average rank"] == ["**1.25**", "1.75", "3.00"]


def test_gofar_against_the_best_other_method(runs_root):
    stats = pytest.importorskip("scipy.stats")
    md = format_markdown(summarize(find_runs(runs_root)), paper=False)
    welch = tables(section(md, "GoFAR against the best other method"))
    assert len(welch) == 3  # one per metric
    ret = welch[0]
    # FetchReach: the best other by return is AM (30.0), above GoFAR (28.17)
    gofar = np.array(FINAL[("FetchReach", "gofar")]["discounted_return"])
    am = np.array(FINAL[("FetchReach", "am")]["discounted_return"])
    p = stats.ttest_ind(gofar, am, equal_var=False).pvalue
    assert ret["FetchReach"][:3] == ["GoFAR", "AM", f"{gofar.mean() - am.mean():+.2f}"]
    assert ret["FetchReach"][3] == f"{p:.3g}"
    assert ret["FetchReach"][4].startswith("worse")
    # FetchPush: WGCSL's two finished seeds are the only rival
    wg = np.array(FINAL[("FetchPush", "wgcsl")]["discounted_return"][:2])
    gp = np.array(FINAL[("FetchPush", "gofar")]["discounted_return"])
    p = stats.ttest_ind(gp, wg, equal_var=False).pvalue
    assert ret["FetchPush"][1] == "WGCSL" and ret["FetchPush"][3] == f"{p:.3g}"
    assert ret["FetchPush"][4] == "better, " + ("significant" if p < 0.05 else "not significant")


def test_exported_summaries_give_the_same_report(runs_root, tmp_path):
    from torchrl_gofar.reports.run_summaries import export_run_summaries

    ckpt = runs_root / "FetchReach/gofar/seed0/checkpoints"
    ckpt.mkdir()
    (ckpt / "last.pt").write_bytes(b"big")
    (runs_root / "FetchReach/gofar/seed0/logs/scalars/train").mkdir(parents=True)
    (runs_root / "FetchReach/gofar/seed0/logs/scalars/train/value_mean.csv").write_text("x\n")
    dest = tmp_path / "committed"
    written = export_run_summaries(runs_root, dest, logs=True)
    assert not list(dest.rglob("*.pt"))
    assert (dest / "FetchReach/gofar/seed0/logs/scalars/train/value_mean.csv").exists()
    n_finished = sum(len(m["discounted_return"]) for m in FINAL.values())
    assert len(written) == 3 * n_finished + 2 + 1  # + the unfinished run's two files, the log
    same = [format_markdown(summarize(find_runs(r)), paper=False) for r in (runs_root, dest)]
    assert same[0] == same[1]
    assert export_run_summaries(runs_root, dest) == []  # unchanged: nothing rewritten
    # the unfinished run finishes: only its new and changed files are copied
    run = runs_root / "FetchPush/wgcsl/seed2"
    (run / "final.json").write_text((runs_root / "FetchPush/wgcsl/seed0/final.json").read_text())
    assert [p.name for p in export_run_summaries(runs_root, tmp_path / "f", finished_only=True)]
    assert [p.relative_to(dest).as_posix() for p in export_run_summaries(runs_root, dest)] == [
        "FetchPush/wgcsl/seed2/final.json"
    ]
    # a finished run trained again from scratch (e.g. in a fresh checkout): its unfinished
    # copy never replaces the finished summary
    again = runs_root / "FetchReach/gofar/seed0"
    (again / "final.json").unlink()
    (again / "eval.csv").write_text("update\n")
    committed = (dest / "FetchReach/gofar/seed0/eval.csv").read_bytes()
    assert export_run_summaries(runs_root, dest) == []
    assert (dest / "FetchReach/gofar/seed0/eval.csv").read_bytes() == committed
    with pytest.raises(ValueError, match="inside a run directory"):
        export_run_summaries(runs_root, run / "copy")
    with pytest.raises(FileNotFoundError):
        export_run_summaries(tmp_path / "missing", dest)


def test_paper_tables(runs_root):
    md = format_markdown(summarize(find_runs(runs_root)), paper=True)
    assert "table 7" not in md  # no ablation variant among the runs
    succ_section = section(md, "Success rate")
    assert "Paper (Ma et al. 2022, table 6)" in succ_section
    assert "all 6 tasks" in succ_section
    ours, paper = tables(succ_section)[:2]
    assert paper["Task"] == ["GoFAR", "WGCSL", "AM"]
    assert list(paper) == ["Task", "FetchReach", "FetchPush", "Average rank"]
    # FetchReach: GoFAR 1.0 and AM 1.0 tie (bold), WGCSL 0.99
    assert paper["FetchReach"] == ["**1.00 ± 0.00**", "0.99 ± 0.01", "**1.00 ± 0.00**"]

    # distance, restricted to these 2 tasks x 3 methods: FetchReach WGCSL/AM tie at
    # 0.007 (1.5 each), GoFAR 3; FetchPush GoFAR 1, WGCSL 2, AM 3
    paper = tables(section(md, "Final distance"))[1]
    assert paper["FetchReach"][1] == "**0.007 ± 0.0043**"  # the paper's extra digit kept
    assert paper["Average rank"] == ["2.00", "**1.75**", "2.25"]
    assert "Paper (Ma et al. 2022, table 4)" in section(md, "Discounted return")
    assert md.count("Best HER relabelling rate") == 1 and "AM 0.5" in md


def test_paper_ablation_table_when_variant_present(tmp_path):
    final = {"discounted_return": 28.0, "final_distance": 0.01, "success_rate": 1.0}
    for algorithm in ("gofar", "gofar_her", "iql"):
        write_run(tmp_path, "FetchReach", algorithm, 0, final, finished_evals(final))
    md = format_markdown(summarize(find_runs(tmp_path)))
    ret = section(md, "Discounted return")
    assert "table 7" not in ret  # the variants have their own section
    ours, main = tables(ret)
    assert ours["Task"] == ["GoFAR", "IQL"] and main["Task"] == ["GoFAR"]
    ablations = section(md, "GoFAR ablations (table 7)")
    ours, paper = tables(ablations)[:2]  # discounted return, then the paper's table 7
    assert ours["Task"] == paper["Task"] == ["GoFAR", "GoFAR (HER)"]
    assert paper["FetchReach"] == ["27.80 ± 0.55", "**28.30 ± 0.65**"]
    assert len(tables(ablations)) == 4  # + final distance and success rate (ours only)
    only = tmp_path / "only"
    write_run(only, "FetchReach", "gofar_her", 0, final, finished_evals(final))
    md = format_markdown(summarize(find_runs(only)))
    assert "Only ablation variants (below)." in section(md, "Success rate")
    assert tables(section(md, "GoFAR ablations (table 7)"))[0]["Task"] == ["GoFAR (HER)"]


def test_ablations_leave_the_main_tables_to_the_comparisons_gofar(tmp_path):
    """With the comparison's GoFAR (``gofar_paper``) and the ablations' base (``gofar``) both
    present, the main tables and their average ranks hold one GoFAR, the ablation table the
    other; the summary figure draws the main comparison only."""
    for algorithm, ret in (("gofar_paper", 12.0), ("gofar", 7.0), ("gofar_her", 11.0)):
        final = {"discounted_return": ret, "final_distance": 0.03, "success_rate": ret / 14}
        write_run(tmp_path, "FetchPush", algorithm, 0, final, finished_evals(final))
    final = {"discounted_return": 10.0, "final_distance": 0.04, "success_rate": 0.7}
    write_run(tmp_path, "FetchPush", "wgcsl", 0, final, finished_evals(final))
    summary = summarize(find_runs(tmp_path))
    md = format_markdown(summary)
    ours = tables(section(md, "Success rate"))[0]
    assert ours["Task"] == ["GoFAR (paper)", "WGCSL"]
    assert ours["Average rank"] == ["**1.00**", "2.00"]
    gofar_vs = section(md, "GoFAR against the best other method")
    assert "| FetchPush | GoFAR (paper) | WGCSL |" in gofar_vs and "GoFAR (HER)" not in gofar_vs
    ablation = tables(section(md, "GoFAR ablations (table 7)"))[0]
    assert ablation["Task"] == ["GoFAR", "GoFAR (HER)"]
    assert ablation["FetchPush"] == ["7.00 (1 seed)", "**11.00 (1 seed)**"]
    assert [s.algorithms for s in [main_comparison(summary)]] == [("gofar_paper", "wgcsl")]


def test_the_ablation_configs_are_variants_of_the_ablation_base():
    """Table 7's GoFAR column is ``ABLATION_BASE``'s runs: each variant config must equal that
    profile but for the variant's own keys."""
    configs = Path(report_tables.__file__).parent.parent / "configs" / "algorithm"
    base = yaml.safe_load((configs / f"{report_tables.ABLATION_BASE}.yaml").read_text())
    # dual_scale scales chi^2's (y+1)^2 term; the KL dual (log mean exp) has none
    extra = {"gofar_her": set(), "gofar_binary": set(), "gofar_kl": {"dual_scale"}}
    for variant, keys in extra.items():
        own = {"name", "variant", *keys}
        cfg = yaml.safe_load((configs / f"{variant}.yaml").read_text())
        assert cfg["variant"] == variant
        assert {k: v for k, v in cfg.items() if k not in own} == {
            k: v for k, v in base.items() if k not in own
        }, variant


def test_gofar_paper_runs_stand_beside_the_papers_gofar_column(tmp_path):
    """``gofar_paper`` (the appendix's settings) is reported next to the paper's GoFAR."""
    final = {"discounted_return": 12.0, "final_distance": 0.02, "success_rate": 0.9}
    for algorithm in ("gofar_paper", "wgcsl"):
        write_run(tmp_path, "FetchPush", algorithm, 0, final, finished_evals(final))
    md = format_markdown(summarize(find_runs(tmp_path)))
    ours, paper = tables(section(md, "Success rate"))[:2]
    assert ours["Task"] == ["GoFAR (paper)", "WGCSL"]
    assert paper["Task"] == ["GoFAR", "WGCSL"]
    assert paper["FetchPush"][0].startswith("**0.88")  # table 6's GoFAR on FetchPush


def test_paper_data():
    t4 = paper_results.PAPER_TABLES["discounted_return"]
    assert t4.number == 4 and t4.values["FetchReach"]["gcsl"] == (20.91, 2.78)
    assert t4.values["DClawTurn"]["am"] == (2.82, 1.71)
    assert t4.average_rank == {"gofar": 1.5, "wgcsl": 3, "gcsl": 4.17, "am": 2.83, "ddpg": 4}
    t5 = paper_results.PAPER_TABLES["final_distance"]
    assert t5.values["FetchSlide"]["ddpg"] == (0.353, 0.248)
    assert t5.average_rank["ddpg"] == 4.5
    t6 = paper_results.PAPER_TABLES["success_rate"]
    assert t6.values["HandReach"]["ddpg"] == (0.023, 0.054)
    assert t6.average_rank["am"] == 3.33
    assert paper_results.PAPER_ABLATION.values["DClawTurn"]["gofar_her"] == (10.51, 3.51)
    assert {r["gofar_kl"] for r in paper_results.PAPER_ABLATION.values.values()} == {(0.0, 0.0)}
    assert paper_results.BEST_HER_RATE["am"]["DClawTurn"] == 1.0
    assert paper_results.PAPER_ALGORITHMS["GoFAR (Binary)"] == "gofar_binary"
    assert "3 seeds" in paper_results.SEEDS_NOTE and paper_results.PAPER_SEEDS == 10


def test_include_unfinished(runs_root):
    summary = summarize(find_runs(runs_root), include_unfinished=True)
    for m in METRICS:
        values = np.array([*FINAL[("FetchPush", "wgcsl")][m], UNFINISHED_LAST[m]])
        stats = summary.cells[("FetchPush", "wgcsl")][m]
        assert stats.mean == pytest.approx(values.mean(), abs=1e-12)
        assert stats.std == pytest.approx(values.std(ddof=1), abs=1e-12)
        assert stats.n == 3 and stats.seeds == (0, 1, 2)
    md = format_markdown(summary, paper=False)
    assert tables(section(md, "Discounted return"))[0]["FetchPush"][1] == "15.00 ± 1.00 (3)"
    assert "last evaluation" in md


def test_build_report_files(runs_root, tmp_path, capsys):
    out = tmp_path / "out"
    result = build_report(runs_root, out)
    assert "unfinished" in capsys.readouterr().err
    names = sorted(p.name for p in result.files)
    assert names == [
        "curves_FetchPush.png",
        "curves_FetchReach.png",
        "results.csv",
        "results.md",
        "summary_success_rate.png",
    ]
    assert (out / "results.md").read_text() == result.markdown
    for name in ("curves_FetchReach.png", "curves_FetchPush.png", "summary_success_rate.png"):
        data = (out / name).read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 1000

    rows = list(csv.DictReader((out / "results.csv").open()))
    assert list(rows[0]) == ["task", "algorithm", "metric", "mean", "std", "n", "seeds"]
    assert len(rows) == 5 * 3  # 5 (task, algorithm) cells x 3 metrics
    by_key = {(r["task"], r["algorithm"], r["metric"]): r for r in rows}
    for (task, algorithm), metrics in FINAL.items():
        for m, values in metrics.items():
            row = by_key[(task, algorithm, m)]
            assert float(row["mean"]) == pytest.approx(np.mean(values), abs=1e-12)
            assert float(row["std"]) == pytest.approx(np.std(values, ddof=1), abs=1e-12)
            assert int(row["n"]) == len(values)
            assert row["seeds"] == " ".join(str(s) for s in range(len(values)))

    runs = tables(section(result.markdown, "Runs"))[0]
    assert runs["FetchPush"][:3] == ["WGCSL", "0, 1, 2", "2 (50/100)"]
    assert runs["FetchReach"][3:7] == ["—", "100", "`aaaaaaaaaaaa`", "yes"]  # none diverged

    # default output directory
    default = build_report(runs_root, plots=False, quiet=True)
    assert default.files == [
        runs_root / "report" / "results.md",
        runs_root / "report" / "results.csv",
    ]


def test_runs_table_gives_wall_time_once_per_process_and_the_machines(tmp_path):
    final = {"discounted_return": 1.0, "final_distance": 0.1, "success_rate": 0.5}
    machine = {"processor": "x86_64", "cpu_count": 2, "torch_threads": 1, "device": "cpu"}
    for seed in (0, 1):  # two seeds stacked in one 100 s process
        run = write_run(tmp_path, "FetchPush", "gcsl", seed, final, finished_evals(final))
        data = json.loads((run / "final.json").read_text())
        data.update(wall_time_s=100.0, stacked_members=2, machine={**machine, "torch": "2.x"})
        (run / "final.json").write_text(json.dumps(data))
    write_run(tmp_path, "FetchPush", "wgcsl", 0, final, finished_evals(final))  # 12.5 s, alone
    md = format_markdown(summarize(find_runs(tmp_path)))
    runs = tables(section(md, "Runs"))[0]
    assert runs["FetchPush"][-1] == "100 s (1 process, 2 seeds)"  # not 200: one process
    assert "Wall time" in runs["Task"][-1]
    note = section(md, "Runs").split("Machines (from `final.json`): ")[1]
    assert note.startswith("x86_64, 2 cores, 1 torch thread, cpu, torch 2.x (2 runs).")
    assert f"{(100 + 12.5) / 3600:,.1f} h in all over 2 processes" in note


def test_dataset_mismatch_warning(tmp_path):
    for seed, sha in enumerate(["1" * 64, "2" * 64]):
        final = {"discounted_return": 1.0 + seed, "final_distance": 0.1, "success_rate": 0.5}
        write_run(tmp_path, "FetchPush", "gcsl", seed, final, finished_evals(final), sha=sha)
    summary = summarize(find_runs(tmp_path))
    assert any("different datasets" in w for w in summary.warnings)
    md = format_markdown(summary)
    assert "**no**" in tables(section(md, "Runs"))[0]["FetchPush"][6]
    assert "`111111111111`" in md and "`222222222222`" in md


def test_summary_figure_bars_and_paper_markers(runs_root, tmp_path, monkeypatch):
    from torchrl_gofar.reports import plots as report_plots

    drawn = {}
    real = report_plots._figure

    def spy(panels):
        fig, axes = real(panels)
        drawn["ax"] = axes[0]
        return fig, axes

    monkeypatch.setattr(report_plots, "_figure", spy)
    summary = summarize(find_runs(runs_root))
    (path,) = report_plots.plot_summary(summary, tmp_path, metric="success_rate")
    assert path.read_bytes()[:8] == PNG_MAGIC
    ax = drawn["ax"]
    # a bar per (algorithm, task): GoFAR, WGCSL, AM x FetchReach, FetchPush (AM's Push is NaN)
    heights = [b.get_height() for b in ax.patches]
    assert len(heights) == 6
    gofar_reach = np.mean(FINAL[("FetchReach", "gofar")]["success_rate"])
    assert heights[0] == pytest.approx(gofar_reach)
    # the paper's markers: GoFAR's FetchReach / FetchPush success in table 6
    paper = paper_results.PAPER_TABLES["success_rate"].values
    ys = [line.get_ydata() for line in ax.get_lines() if line.get_marker() == "D"]
    assert list(ys[0]) == [paper["FetchReach"]["gofar"][0], paper["FetchPush"]["gofar"][0]]
    assert report_plots.plot_summary(summary, tmp_path, metric="not_reported") == []


def test_curves_unaligned_grids(tmp_path):
    # seeds that never evaluated at the same update: each seed drawn faintly
    final = {"discounted_return": 1.0, "final_distance": 0.1, "success_rate": 0.5}
    write_run(tmp_path, "Custom", "mine", 0, None, [(10, final), (30, final)])
    write_run(tmp_path, "Custom", "mine", 1, None, [(20, final), (40, final)])
    write_run(tmp_path, "Custom", "other", 0, None, [])  # no evaluation yet
    paths = plot_learning_curves(find_runs(tmp_path), tmp_path / "figs")
    assert [p.name for p in paths] == ["curves_Custom.png"]
    assert paths[0].read_bytes()[:8] == PNG_MAGIC


def test_only_unfinished_runs(tmp_path):
    final = {"discounted_return": 1.0, "final_distance": 0.1, "success_rate": 0.5}
    write_run(tmp_path, "FetchReach", "gofar", 0, None, [(10, final)])
    result = build_report(tmp_path, tmp_path / "out", quiet=True)
    assert "No finished runs yet." in result.markdown
    assert (tmp_path / "out" / "results.csv").read_text().strip() == (
        "task,algorithm,metric,mean,std,n,seeds"
    )
    assert (tmp_path / "out" / "curves_FetchReach.png").read_bytes()[:8] == PNG_MAGIC


def test_hidden_directories_skipped(runs_root):
    # Hydra keeps a copy of the config in <run>/.hydra/config.yaml: not a second run
    run = runs_root / "FetchReach" / "gofar" / "seed0"
    (run / ".hydra").mkdir()
    (run / ".hydra" / "config.yaml").write_text((run / "config.yaml").read_text())
    assert len(find_runs(runs_root)) == 15


def test_duplicate_seed_error(runs_root):
    final = {m: FINAL[("FetchReach", "gofar")][m][0] for m in METRICS}
    dup = write_run(runs_root, "FetchReach", "gofar", 0, final, [], where="again/seed0")
    with pytest.raises(ValueError, match="two runs") as info:
        find_runs(runs_root)
    assert str(dup) in str(info.value)
    assert str(runs_root / "FetchReach" / "gofar" / "seed0") in str(info.value)


def _divergence_runs(root, divergences=("chi2", "kl"), seeds=(0, 1)):
    # GoFAR runs differing only in algorithm.divergence, each in its own tree, and a WGCSL run
    for d, divergence in enumerate(divergences):
        for seed in seeds:
            final = {
                "discounted_return": 20.0 + d + seed,
                "final_distance": 0.1,
                "success_rate": 0.5,
            }
            where = f"{divergence}/FetchReach/gofar/seed{seed}"
            evals = finished_evals(final)
            write_run(
                root,
                "FetchReach",
                "gofar",
                seed,
                final,
                evals,
                where=where,
                algorithm_divergence=divergence,
            )
    final = {"discounted_return": 10.0, "final_distance": 0.2, "success_rate": 0.4}
    write_run(root, "FetchReach", "wgcsl", 0, final, finished_evals(final))


def test_runs_differing_in_config_get_labels(tmp_path):
    # two GoFAR runs of one task and seed that differ in algorithm.divergence: two methods
    _divergence_runs(tmp_path)
    runs = find_runs(tmp_path)
    assert [(r.label, r.seed) for r in runs] == [
        ("gofar [divergence=chi2]", 0),
        ("gofar [divergence=chi2]", 1),
        ("gofar [divergence=kl]", 0),
        ("gofar [divergence=kl]", 1),
        ("wgcsl", 0),
    ]
    summary = summarize(runs)
    assert summary.algorithms == ("gofar [divergence=chi2]", "gofar [divergence=kl]", "wgcsl")
    assert summary.cells[("FetchReach", "gofar [divergence=kl]")]["discounted_return"].mean == 21.5
    assert summary.algorithm("gofar [divergence=kl]") == "gofar"

    result = build_report(tmp_path, tmp_path / "out", quiet=True)
    ret = section(result.markdown, "Discounted return")
    ours, paper = tables(ret)[:2]
    assert ours["Task"] == ["GoFAR [divergence=chi2]", "GoFAR [divergence=kl]", "WGCSL"]
    assert ours["FetchReach"] == ["20.50 ± 0.71 (2)", "**21.50 ± 0.71 (2)**", "10.00 (1 seed)"]
    assert ours["Average rank"] == ["2.00", "**1.00**", "3.00"]
    assert paper["Task"] == ["GoFAR", "WGCSL"]  # the paper's columns: by algorithm, once each
    listed = section(result.markdown, "Runs").splitlines()
    assert "| FetchReach | GoFAR [divergence=kl] | 0, 1 |" in "\n".join(listed)
    rows = list(csv.DictReader((tmp_path / "out" / "results.csv").open()))
    assert sorted({r["algorithm"] for r in rows}) == [
        "gofar [divergence=chi2]",
        "gofar [divergence=kl]",
        "wgcsl",
    ]
    assert (tmp_path / "out" / "curves_FetchReach.png").read_bytes()[:8] == PNG_MAGIC

    # a key outside the algorithm section tells runs apart too, after the algorithm's keys
    final = {"discounted_return": 1.0, "final_distance": 0.1, "success_rate": 0.5}
    where = "cosine/FetchReach/gofar/seed0"
    write_run(
        tmp_path,
        "FetchReach",
        "gofar",
        0,
        final,
        [],
        where=where,
        algorithm_divergence="kl",
        lr_schedule="cosine",
    )
    labels = {r.label for r in find_runs(tmp_path)}
    assert "gofar [divergence=kl, lr_schedule=cosine]" in labels
    assert "gofar [divergence=chi2, lr_schedule=unset]" in labels


def test_explicit_label(tmp_path):
    # config.yaml's label wins: used verbatim, also where no other run clashes
    _divergence_runs(tmp_path, divergences=("chi2",), seeds=(0,))
    final = {"discounted_return": 25.0, "final_distance": 0.1, "success_rate": 0.5}
    where = "kl/FetchReach/gofar/seed0"
    write_run(
        tmp_path,
        "FetchReach",
        "gofar",
        0,
        final,
        [],
        where=where,
        algorithm_divergence="kl",
        label="GoFAR, KL",
    )
    write_run(tmp_path, "FetchPush", "gcsl", 0, final, [], label="my GCSL")
    summary = summarize(find_runs(tmp_path))
    assert summary.algorithms == ("gofar", "GoFAR, KL", "wgcsl", "my GCSL")
    md = format_markdown(summary)
    ours, paper = tables(section(md, "Discounted return"))[:2]
    assert ours["Task"] == ["GoFAR", "GoFAR, KL", "WGCSL", "my GCSL"]
    assert ours["FetchReach"][:2] == ["20.00 (1 seed)", "**25.00 (1 seed)**"]
    assert paper["Task"] == ["GoFAR", "WGCSL", "GCSL"]


def test_true_duplicates_and_label_clashes_raise(tmp_path):
    # the same config and seed in two directories is still one run twice
    _divergence_runs(tmp_path, divergences=("kl", "chi2"), seeds=(0,))
    final = {"discounted_return": 1.0, "final_distance": 0.1, "success_rate": 0.5}
    again = write_run(
        tmp_path,
        "FetchReach",
        "gofar",
        0,
        final,
        [],
        where="again/seed0",
        algorithm_divergence="kl",
    )
    same = "two runs of task=FetchReach algorithm=gofar seed=0 with the same config"
    with pytest.raises(ValueError, match=same) as info:
        find_runs(tmp_path)
    message = str(info.value)
    assert str(again) in message and str(tmp_path / "kl/FetchReach/gofar/seed0") in message

    # one explicit label on two configs of one task and seed
    (again / "config.yaml").write_text((again / "config.yaml").read_text() + "label: mine\n")
    other = write_run(
        tmp_path, "FetchReach", "gofar", 0, final, [], where="other/seed0", label="mine"
    )
    with pytest.raises(ValueError, match="labelled 'mine'"):
        find_runs(tmp_path)

    # one label for two algorithms
    other.joinpath("config.yaml").unlink()
    write_run(tmp_path, "FetchReach", "gcsl", 1, final, [], label="mine")
    with pytest.raises(ValueError, match="the label 'mine' names runs of two algorithms"):
        find_runs(tmp_path)


def test_root_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="nowhere"):
        find_runs(tmp_path / "nowhere")
    (tmp_path / "empty" / "sub").mkdir(parents=True)
    with pytest.raises(ValueError, match="config.yaml"):
        build_report(tmp_path / "empty")


@pytest.mark.parametrize(
    ("filename", "content", "message"),
    [
        ("eval.csv", "update,discounted_return\n0,1.0\n", "eval.csv: missing column"),
        ("eval.csv", ",".join(HEADER) + "\n0,0,1,x,0,0,0,0,0\n", "eval.csv, line 2"),
        ("final.json", "{not json", "final.json"),
        ("final.json", json.dumps({"metrics": {"success_rate": 1.0}}), "final.json"),
        ("config.yaml", "task: {name: FetchReach}\nseed: 0\nupdates: 1\n", "config.yaml"),
        ("config.yaml", "[unclosed", "config.yaml"),
        (
            "config.yaml",
            "algorithm: gofar\ntask: FetchReach\nseed: 0\nupdates: 1\nlabel: 3\n",
            "label",
        ),
    ],
)
def test_malformed_files(tmp_path, filename, content, message):
    final = {"discounted_return": 1.0, "final_distance": 0.1, "success_rate": 0.5}
    run = write_run(tmp_path, "FetchReach", "gofar", 0, final, finished_evals(final))
    (run / filename).write_text(content)
    with pytest.raises(ValueError, match=message) as info:
        find_runs(tmp_path)
    assert str(run / filename) in str(info.value)


def _cli_main():
    spec = importlib.util.spec_from_file_location("report_cli", REPO / "recipes" / "report.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main


def test_cli_options_in_process(runs_root, tmp_path, capsys):
    main = _cli_main()
    out = tmp_path / "cli"
    argv = [str(runs_root), "--out", str(out), "--metrics", "success_rate", "--no-paper"]
    assert main([*argv, "--no-plots", "--include-unfinished"]) == 0
    captured = capsys.readouterr()
    assert "## Success rate" in captured.out and "## Discounted return" not in captured.out
    assert "Paper (" not in captured.out
    assert "0.70 ± 0.10 (3)" in captured.out  # the unfinished seed entered the table
    assert not list(out.glob("*.png"))
    assert f"wrote {out / 'results.csv'}" in captured.err

    assert main([str(tmp_path / "missing")]) == 2
    assert "error:" in capsys.readouterr().err


def test_cli_embeds_the_report_between_the_documents_markers(runs_root, tmp_path, capsys):
    from torchrl_gofar.reports.embed import embed_report, embedded_block

    main = _cli_main()
    doc = tmp_path / "results.md"
    head = "# My results\n\nIntro ``## not a heading``.\n\n```\n## in a fence\n```\n"
    tail = "\n## Discussion\n\nMine.\n"
    doc.write_text(head + "<!-- report:begin (generated) -->\nstale\n<!-- report:end -->" + tail)
    argv = [str(runs_root), "--out", str(tmp_path / "out"), "--no-plots", "--embed", str(doc)]
    assert main(argv) == 0
    text, report = doc.read_text(), (tmp_path / "out" / "results.md").read_text()
    assert text.startswith(head) and text.endswith(tail) and "stale" not in text
    block = embedded_block(text)
    assert not block.startswith("# Results") and "\n### Success rate (higher is better)" in block
    assert "\n## Success rate" not in block  # every heading one level down
    assert block.count("\n|") == report.count("\n|")  # every table row, none lost
    assert embed_report(report, text) == text  # what the committed-results test checks
    assert f"wrote {doc}" in capsys.readouterr().err
    # a document without its markers: an error before anything is written
    bare = tmp_path / "bare.md"
    bare.write_text("# no markers\n")
    out = tmp_path / "out2"
    assert main([str(runs_root), "--out", str(out), "--no-plots", "--embed", str(bare)]) == 2
    assert "report:begin" in capsys.readouterr().err
    assert not out.exists() and bare.read_text() == "# no markers\n"
    twice = "<!-- report:begin -->\n<!-- report:end -->\n" * 2
    with pytest.raises(ValueError, match="exactly one"):
        embed_report("# R\n", twice)


def test_cli_end_to_end(runs_root, tmp_path):
    out = tmp_path / "report out"
    proc = subprocess.run(
        [sys.executable, "recipes/report.py", str(runs_root), "--out", str(out)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("# Results")
    assert "Paper (Ma et al. 2022, table 6)" in proc.stdout
    assert "warning:" in proc.stderr and "unfinished" in proc.stderr
    for name in ("results.md", "results.csv", "curves_FetchReach.png", "curves_FetchPush.png"):
        assert f"wrote {out / name}" in proc.stderr
        assert (out / name).stat().st_size > 0
    assert (out / "results.md").read_text() == proc.stdout


def test_training_diagnostics_figure(tmp_path):
    from torchrl_gofar.reports.plots import load_train_scalars, plot_training_diagnostics

    final = {"discounted_return": 1.0, "final_distance": 0.1, "success_rate": 0.5}
    gofar = [
        write_run(tmp_path, "FetchPush", "gofar", s, final, finished_evals(final)) for s in (0, 1)
    ]
    write_run(tmp_path, "FetchPush", "wgcsl", 0, final, finished_evals(final))  # no diagnostics
    write_run(tmp_path, "FetchReach", "gcsl", 0, final, finished_evals(final))
    for seed, run in enumerate(gofar):
        train = run / "logs" / "scalars" / "train"
        (train / "discriminator").mkdir(parents=True)
        for name in ("value_mean", "value_fixed_point", "discriminator/logits_positive"):
            # the CSV logger's layout: "step,value" rows, no header
            rows = [f"{step},{seed + step / 100}" for step in (100, 200, 300)]
            (train / f"{name}.csv").write_text("\n".join(rows) + "\n")
    (gofar[0] / "logs/scalars/train/value_mean.csv").write_text("100,1.0\n200,2.0\n300")  # torn
    runs = find_runs(tmp_path)
    scalars = load_train_scalars(next(r for r in runs if r.path == gofar[0]), ["value_mean", "x"])
    assert list(scalars) == ["value_mean"]
    np.testing.assert_array_equal(scalars["value_mean"], [[100, 1.0], [200, 2.0]])
    paths = plot_training_diagnostics(runs, tmp_path / "out")
    assert [p.name for p in paths] == ["diagnostics_FetchPush.png"]  # FetchReach: no GoFAR logs
    assert paths[0].stat().st_size > 10_000


def test_one_evaluation_per_run_gets_readable_axes():
    """A lone point is not centred in a 5% range; success always spans [0, 1]."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from torchrl_gofar.reports.plots import readable_limits

    fig = Figure()
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    ax.plot([10_000], [0.3], marker="o")
    readable_limits(ax, "success_rate")
    assert ax.get_xlim() == (0.0, 11_000.0) and ax.get_ylim() == (-0.03, 1.03)
    other = fig.add_subplot(2, 1, 2)
    other.plot([0, 5_000, 10_000], [0.1, 0.2, 0.15])
    before = other.get_xlim()
    readable_limits(other, "final_distance")
    assert other.get_xlim() == before  # several points: matplotlib's own range
