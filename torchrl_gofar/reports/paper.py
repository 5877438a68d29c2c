"""The published GoFAR results, as data (for side-by-side comparison in reports).

Source: Y. J. Ma, J. Yan, D. Jayaraman, O. Bastani, "How Far I'll Go: Offline
Goal-Conditioned Reinforcement Learning via f-Advantage Regression", NeurIPS 2022
(arXiv:2206.03023):

* appendix H.1, table 4 (discounted return), table 5 (final distance) and
  table 6 (success rate) for GoFAR and the baselines WGCSL, GCSL, AM, DDPG;
* table 7, the GoFAR ablations (discounted return): GoFAR (HER), GoFAR (Binary),
  GoFAR (KL). Its GoFAR column is a separate set of runs and differs from
  table 4 (e.g. FetchReach 27.8 vs 28.2).

Each cell is ``(mean, std)`` over seeds. Seed count: the table captions say
"averaged over 10 random seeds", but appendix G.2 says the experiments use 3
seeds; :data:`PAPER_SEEDS` follows the captions and :data:`SEEDS_NOTE` records
the discrepancy. Table 4 gives, in parentheses, the best HER relabelling rate
found for each baseline; :data:`BEST_HER_RATE` holds those rates (they apply to
all three metric tables, which report the same runs).

The paper's own "average rank" rows (over all 6 tasks and 5 methods) are kept
verbatim in :attr:`PaperTable.average_rank`. They do not all match a
recomputation from the table cells with tied ranks averaged (e.g. table 4,
where WGCSL, GCSL and DDPG tie at 0.0 on D'ClawTurn, gives WGCSL 2.83, not 3),
so reports recompute ranks over whatever subset they show.

Names are this library's: paper method names map through :data:`PAPER_ALGORITHMS`
(``"GoFAR (HER)" -> "gofar_her"``), the table's "FetchPick" is ``FetchPickAndPlace``
and D'ClawTurn is ``DClawTurn``.

>>> PAPER_TABLES["success_rate"].values["FetchReach"]["gofar"]
(1.0, 0.0)
>>> [t.number for t in paper_tables_for("discounted_return")]
[4, 7]
>>> BEST_HER_RATE["ddpg"]["FetchReach"], BEST_HER_RATE["ddpg"]["FetchPush"]
(0.2, 0.5)
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

__all__ = [
    "BEST_HER_RATE",
    "PAPER_ABLATION",
    "PAPER_ALGORITHMS",
    "PAPER_COLUMN_OF",
    "PAPER_CITATION",
    "PAPER_SEEDS",
    "PAPER_TABLES",
    "PAPER_TASKS",
    "SEEDS_NOTE",
    "PaperTable",
    "paper_column",
    "paper_tables_for",
]

PAPER_CITATION = "Ma et al. 2022"
PAPER_SEEDS = 10
SEEDS_NOTE = (
    'the captions of tables 4-6 say "averaged over 10 random seeds"; appendix G.2 says 3 seeds'
)

#: paper method name -> this library's algorithm name
PAPER_ALGORITHMS: dict[str, str] = {
    "GoFAR": "gofar",
    "WGCSL": "wgcsl",
    "GCSL": "gcsl",
    "AM": "am",
    "DDPG": "ddpg",
    "GoFAR (HER)": "gofar_her",
    "GoFAR (Binary)": "gofar_binary",
    "GoFAR (KL)": "gofar_kl",
}

#: library algorithms reported in another algorithm's column of the paper's tables:
#: ``gofar_paper`` is GoFAR with the appendix's settings (the paper's own GoFAR column)
PAPER_COLUMN_OF: dict[str, str] = {"gofar_paper": "gofar"}


def paper_column(algorithm: str) -> str:
    """The paper's column an algorithm's runs stand beside (``gofar_paper`` -> ``gofar``).

    >>> paper_column("gofar_paper"), paper_column("wgcsl")
    ('gofar', 'wgcsl')
    """
    return PAPER_COLUMN_OF.get(algorithm, algorithm)


#: the paper's row order ("FetchPick" in the tables is FetchPickAndPlace)
PAPER_TASKS: tuple[str, ...] = (
    "FetchReach",
    "FetchPickAndPlace",
    "FetchPush",
    "FetchSlide",
    "HandReach",
    "DClawTurn",
)


@dataclass(frozen=True)
class PaperTable:
    """One results table of the paper.

    Attributes:
        number: the table number in the paper.
        metric: ``"discounted_return"``, ``"final_distance"`` or ``"success_rate"``.
        caption: a short description.
        values: ``task -> algorithm -> (mean, std)``.
        average_rank: the paper's published average-rank row (all its tasks and
            methods), or ``None`` where the table has none.
    """

    number: int
    metric: str
    caption: str
    values: Mapping[str, Mapping[str, tuple[float, float]]]
    average_rank: Mapping[str, float] | None = None

    @property
    def algorithms(self) -> tuple[str, ...]:
        """The table's algorithms, in its column order."""
        return tuple(next(iter(self.values.values())))

    @property
    def tasks(self) -> tuple[str, ...]:
        """The table's tasks, in its row order."""
        return tuple(self.values)


_MAIN = ("gofar", "wgcsl", "gcsl", "am", "ddpg")
_ABLATION = ("gofar", "gofar_her", "gofar_binary", "gofar_kl")


def _table(algorithms: tuple[str, ...], rows: list[list[tuple[float, float]]]):
    # rows follow PAPER_TASKS; columns follow ``algorithms``
    return {
        task: dict(zip(algorithms, row, strict=True))
        for task, row in zip(PAPER_TASKS, rows, strict=True)
    }


def _ranks(values: list[float]) -> dict[str, float]:
    return dict(zip(_MAIN, values, strict=True))


_RETURN = PaperTable(
    4,
    "discounted_return",
    "discounted return",
    _table(
        _MAIN,
        [
            [(28.2, 0.61), (21.9, 2.13), (20.91, 2.78), (30.1, 0.32), (29.8, 0.59)],
            [(19.7, 2.57), (9.84, 2.58), (8.94, 3.09), (18.4, 3.51), (16.8, 3.10)],
            [(18.2, 3.00), (14.7, 2.65), (13.4, 3.02), (14.0, 2.81), (12.5, 4.93)],
            [(2.47, 1.44), (2.73, 1.64), (1.75, 1.3), (1.46, 1.38), (1.08, 1.35)],
            [(11.5, 5.26), (5.97, 4.81), (1.37, 2.21), (0.0, 0.0), (0.81, 1.73)],
            [(9.34, 3.15), (0.0, 0.0), (0.0, 0.0), (2.82, 1.71), (0.0, 0.0)],
        ],
    ),
    _ranks([1.5, 3, 4.17, 2.83, 4]),
)

_DISTANCE = PaperTable(
    5,
    "final_distance",
    "final distance",
    _table(
        _MAIN,
        [
            [(0.018, 0.003), (0.007, 0.0043), (0.008, 0.008), (0.007, 0.001), (0.041, 0.005)],
            [(0.036, 0.013), (0.094, 0.043), (0.108, 0.060), (0.040, 0.020), (0.043, 0.021)],
            [(0.033, 0.008), (0.041, 0.020), (0.042, 0.018), (0.070, 0.039), (0.060, 0.026)],
            [(0.120, 0.02), (0.173, 0.04), (0.204, 0.051), (0.198, 0.059), (0.353, 0.248)],
            [(0.024, 0.009), (0.035, 0.012), (0.038, 0.013), (0.037, 0.004), (0.038, 0.013)],
            [(0.92, 0.28), (1.49, 0.26), (1.54, 0.15), (1.28, 0.26), (1.54, 0.13)],
        ],
    ),
    _ranks([1.5, 2.33, 4.25, 2.67, 4.5]),
)

_SUCCESS = PaperTable(
    6,
    "success_rate",
    "success rate",
    _table(
        _MAIN,
        [
            [(1.0, 0.0), (0.99, 0.01), (0.98, 0.05), (1.0, 0.0), (0.99, 0.02)],
            [(0.84, 0.12), (0.54, 0.16), (0.54, 0.20), (0.78, 0.15), (0.81, 0.13)],
            [(0.88, 0.09), (0.76, 0.12), (0.72, 0.15), (0.67, 0.14), (0.65, 0.18)],
            [(0.18, 0.12), (0.18, 0.14), (0.17, 0.13), (0.11, 0.09), (0.08, 0.11)],
            [(0.40, 0.20), (0.25, 0.23), (0.047, 0.10), (0.0, 0.0), (0.023, 0.054)],
            [(0.26, 0.13), (0.0, 0.0), (0.0, 0.0), (0.13, 0.14), (0.01, 0.02)],
        ],
    ),
    _ranks([1, 3, 4, 3.33, 3.67]),
)

PAPER_ABLATION = PaperTable(
    7,
    "discounted_return",
    "GoFAR ablations, discounted return",
    _table(
        _ABLATION,
        [
            [(27.8, 0.55), (28.3, 0.65), (26.1, 1.14), (0.0, 0.0)],
            [(19.5, 4.13), (19.8, 2.82), (17.4, 1.78), (0.0, 0.0)],
            [(18.9, 3.87), (20.5, 2.29), (17.4, 2.67), (0.0, 0.0)],
            [(3.67, 0.78), (3.85, 0.80), (3.69, 1.75), (0.0, 0.0)],
            [(11.9, 3.00), (8.02, 5.70), (6.01, 1.62), (0.0, 0.0)],
            [(9.34, 3.15), (10.51, 3.51), (5.13, 4.05), (0.0, 0.0)],
        ],
    ),
    None,
)

#: metric -> the main comparison table (4, 5, 6)
PAPER_TABLES: dict[str, PaperTable] = {t.metric: t for t in (_RETURN, _DISTANCE, _SUCCESS)}

#: algorithm -> task -> best HER relabelling rate (table 4, in parentheses)
BEST_HER_RATE: dict[str, dict[str, float]] = {
    "wgcsl": dict.fromkeys(PAPER_TASKS, 1.0),
    "gcsl": dict.fromkeys(PAPER_TASKS, 1.0),
    "am": {**dict.fromkeys(PAPER_TASKS, 0.5), "DClawTurn": 1.0},
    "ddpg": {**dict.fromkeys(PAPER_TASKS, 0.5), "FetchReach": 0.2, "DClawTurn": 0.2},
}


def paper_tables_for(metric: str) -> list[PaperTable]:
    """The paper's tables reporting ``metric``: the main one first, then table 7 if any.

    >>> [t.number for t in paper_tables_for("final_distance")]
    [5]
    """
    tables = [PAPER_TABLES[metric]] if metric in PAPER_TABLES else []
    if PAPER_ABLATION.metric == metric:
        tables.append(PAPER_ABLATION)
    return tables
