"""A generated report kept inside a hand-written document, between two markers.

``docs/results.md`` explains the comparison; its tables come from the committed
run summaries. :func:`embed_report` puts a report's Markdown (without its title,
headings shifted one level down) between ``<!-- report:begin ... -->`` and
``<!-- report:end -->``, leaving every other line of the document as it was, so
``python recipes/report.py RUNS --out OUT --embed docs/results.md`` refreshes the
numbers and a test (``tests/test_committed_results.py``) can check that nobody
edited them by hand.
"""

from __future__ import annotations

import re

__all__ = ["BEGIN", "END", "embed_report", "embedded_block", "shift_headings"]

BEGIN = "<!-- report:begin"
END = "<!-- report:end -->"
_BEGIN_LINE = re.compile(r"^<!-- report:begin\b.*-->$")


def shift_headings(markdown: str, levels: int = 1) -> str:
    """Every ATX heading ``levels`` deeper (outside fenced code blocks).

    >>> shift_headings("## A\\ntext\\n```\\n# not a heading\\n```\\n### B")
    '### A\\ntext\\n```\\n# not a heading\\n```\\n#### B'
    """
    if levels < 0:
        raise ValueError(f"levels must be >= 0, got {levels}")
    out, fenced = [], False
    for line in markdown.split("\n"):
        if line.startswith("```"):
            fenced = not fenced
        elif not fenced and re.match(r"#{1,6} ", line):
            line = "#" * levels + line
        out.append(line)
    return "\n".join(out)


def _block(report_markdown: str, levels: int) -> str:
    lines = report_markdown.rstrip("\n").split("\n")
    if lines and lines[0].startswith("# "):  # the report's own title: the document has one
        lines = lines[1:]
    while lines and not lines[0].strip():
        lines = lines[1:]
    return shift_headings("\n".join(lines), levels)


def _markers(document: str) -> tuple[int, int, list[str]]:
    lines = document.split("\n")
    begins = [i for i, line in enumerate(lines) if _BEGIN_LINE.match(line.strip())]
    ends = [i for i, line in enumerate(lines) if line.strip() == END]
    if len(begins) != 1 or len(ends) != 1 or ends[0] < begins[0]:
        raise ValueError(
            f"the document needs exactly one '{BEGIN} ... -->' line followed by one '{END}' "
            f"line (found {len(begins)} and {len(ends)})"
        )
    return begins[0], ends[0], lines


def embedded_block(document: str) -> str:
    """The text between the document's markers (without them)."""
    begin, end, lines = _markers(document)
    return "\n".join(lines[begin + 1 : end]).strip("\n")


def embed_report(report_markdown: str, document: str, *, levels: int = 1) -> str:
    """``document`` with the text between its markers replaced by the report.

    The report's ``# `` title is dropped and its headings shifted ``levels`` deeper;
    the marker lines themselves (the begin line may say how to regenerate) stay.

    >>> doc = "# Doc\\n<!-- report:begin (generated) -->\\nold\\n<!-- report:end -->\\nend"
    >>> print(embed_report("# Results\\n\\n## Success\\n| a |", doc))
    # Doc
    <!-- report:begin (generated) -->
    ### Success
    | a |
    <!-- report:end -->
    end

    Raises:
        ValueError: without exactly one begin marker line followed by one end marker line.
    """
    begin, end, lines = _markers(document)
    return "\n".join([*lines[: begin + 1], _block(report_markdown, levels), *lines[end:]])
