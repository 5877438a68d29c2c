"""Reliability battery: bad inputs a realistic (or adversarial) user gives the recipes and the library.

Every case runs in fresh Python processes (each with a timeout; a hung one is
killed with its process group) and is classified from what happened:

=====================  ==========================================================
``code executed``      a marker file that a payload inside a crafted file or config
                       value would create exists afterwards
``signal crash``       killed by a signal (SIGSEGV, SIGABRT, SIGBUS, ...)
``data lost``          a dataset or a live run's files lost or changed by the case
``silent acceptance``  exit 0 (or a wrong result) where the input had to be refused
``traceback``          a Python traceback (or Hydra's "Error executing job" wrapper)
``unclear``            refused without a traceback, but the message does not name
                       the problem (or is another library's text)
``slow``               refused clearly, but later than the case allows (5 s for a
                       bad command-line value)
``timeout``            still running at the case's time limit (killed)
``leak``               processes or partial files left behind
``one-line error``     a non-zero exit with one message naming the problem
``correct handling``   the right behaviour where the input must work (restore,
                       resume, lock, a user's plugin, ...)
``skipped``            could not be set up here (e.g. no root for a tmpfs)
=====================  ==========================================================

The cases are grouped as issue 34 grouped its findings: code execution,
signal crashes, data loss, tracebacks instead of one-line errors, silent
acceptance, slow refusal and new-user frictions; the report counts outcomes
per group and in total. Only ``one-line error``, ``correct handling`` and
``skipped`` are passes.

Usage (about 20 minutes on the 2-core machine at load ~2; each train.py start imports
torch and torchrl)::

    OMP_NUM_THREADS=1 python benchmarks/reliability_battery.py              # all cases
    python benchmarks/reliability_battery.py --only checkpoint NaN          # names containing either
    python benchmarks/reliability_battery.py --group "data loss" --json out.json
    python benchmarks/reliability_battery.py --list                         # names, no run

The full-disk and read-only cases mount small tmpfs filesystems and read-only
bind mounts and need root; without it they are reported as ``skipped`` (the
read-only ones fall back to ``chmod``, which root would ignore).
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import io
import json
import os
import re
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import textwrap
import time
import zlib
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
TRAIN = str(ROOT / "recipes" / "train.py")

CODE = "code executed"
SIGNAL = "signal crash"
LOST = "data lost"
SILENT = "silent acceptance"
TRACE = "traceback"
UNCLEAR = "unclear"
SLOW = "slow"
TIMEOUT = "timeout"
LEAK = "leak"
ONE_LINE = "one-line error"
CORRECT = "correct handling"
SKIPPED = "skipped"
CATEGORIES = (
    CODE,
    SIGNAL,
    LOST,
    SILENT,
    TRACE,
    UNCLEAR,
    SLOW,
    TIMEOUT,
    LEAK,
    ONE_LINE,
    CORRECT,
    SKIPPED,
)
PASSES = (ONE_LINE, CORRECT, SKIPPED)

GROUPS = {
    "code execution": "a dataset directory, a pickle, a checkpoint, an npz or a config value "
    "that would run code",
    "signal crashes": "inputs that crashed or could crash the interpreter (deep nesting, "
    "os:abort, SIGBUS from a memory map)",
    "data loss": "kills between a save's renames, refused second runs on a live run, "
    "kill -9, writes that fail",
    "tracebacks": "inputs that gave a traceback instead of one line naming the file or key",
    "silent acceptance": "inputs that were accepted without a word (bad counters, strings as "
    "numbers, links, bombs, divergence without NaN)",
    "slow refusal": "bad command-line values: one line naming the key, in under 5 s",
    "new-user frictions": "what a new user following the docs meets",
}

#: a bad command-line value must be answered within this many seconds (issue 34)
FAST_S = 5.0


@dataclass
class Result:
    rc: int
    out: str
    seconds: float
    timed_out: bool = False


@dataclass
class Case:
    name: str
    group: str
    run: Callable[[Path], tuple[str, str]]  # -> (category, detail)
    outcome: tuple[str, str] = field(default=("", ""))
    seconds: float = 0.0


def _env(extra: dict | None = None) -> dict:
    return {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1", **(extra or {})}


def sh(
    cmd: list[str],
    cwd: Path = ROOT,
    timeout: float = 300,
    env: dict | None = None,
    fsize_kib: int | None = None,
) -> Result:
    """``cmd`` in its own process group, killed with it at ``timeout``; ``fsize_kib`` runs it
    under ``ulimit -f`` (a file-size limit, in KiB)."""
    if fsize_kib is not None:
        cmd = ["bash", "-c", f'ulimit -f {int(fsize_kib)} && exec "$@"', "bash", *cmd]
    t0 = time.perf_counter()
    p = subprocess.Popen(
        cmd,
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=_env(env),
        start_new_session=True,
    )
    try:
        out, _ = p.communicate(timeout=timeout)
        timed_out = False
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, signal.SIGKILL)
        out, _ = p.communicate()
        out += f"\n[killed: still running after {timeout:.0f} s]"
        timed_out = True
    return Result(p.returncode, out, time.perf_counter() - t0, timed_out)


def py(code: str, **kw) -> Result:
    """Run a library snippet; a raised exception prints ``RAISED Type: message`` and exits 3."""
    wrapped = (
        "import sys, warnings\nwarnings.simplefilter('always')\ntry:\n"
        + textwrap.indent(textwrap.dedent(code), "    ")
        + "\nexcept BaseException as e:\n"
        "    print(f'RAISED {type(e).__name__}: {e}'.splitlines()[0], file=sys.stderr)\n"
        "    sys.exit(3)\n"
    )
    return sh([PY, "-c", wrapped], **kw)


def _is_traceback(out: str) -> bool:
    return "Traceback (most recent call last)" in out or "Error executing job" in out


# a refusal's own line: ours, an exception's, argparse's or Hydra's (whose text goes on with
# the options it knows)
_MESSAGE = re.compile(r"^(RAISED |error: |\S*Error: |\S+\.py: error: |(In '\w+': )?Could not )")


def _last_line(out: str) -> str:
    """The message of a run: its last error line if any (progress bars, warnings and the
    summary skipped), else its last line."""
    lines = [line.strip() for line in re.split(r"[\r\n]+", out) if line.strip()]
    lines = [line for line in lines if not line.startswith("Set the environment variable HYDRA")]
    for line in reversed(lines):
        if _MESSAGE.match(line):
            return line[:240]
        at = line.find("error: ")
        if at > 0 and line[at - 1] in "]?)":  # printed right after a progress bar
            return line[at:][:240]
    return lines[-1][:240] if lines else ""


def _crashed(r: Result) -> tuple[str, str] | None:
    """The outcome of a process that hung or died of a signal, else ``None``."""
    if r.timed_out:
        return TIMEOUT, _last_line(r.out)
    if r.rc < 0 or r.rc >= 128:
        name = signal.Signals(-r.rc if r.rc < 0 else r.rc - 128).name
        return SIGNAL, f"exit {r.rc} ({name}): {_last_line(r.out)[:120]}"
    return None


def classify_error(r: Result, mention: str, raised: str | None = None) -> tuple[str, str]:
    """A case whose input must be refused with a message matching ``mention``; ``raised``: a
    regex of the exception type(s) a library call must raise."""
    detail = _last_line(r.out)
    if (crash := _crashed(r)) is not None:
        return crash
    if r.rc == 0:
        return SILENT, "exit 0: " + detail
    if _is_traceback(r.out):
        return TRACE, detail
    if raised is not None and "RAISED" in r.out and not re.search(rf"RAISED (?:{raised}):", r.out):
        # an exception the library does not document for this input: what a user sees as a
        # traceback (the snippet's wrapper prints only its last line)
        return TRACE, "undocumented exception: " + detail
    if re.search(mention, r.out, re.IGNORECASE | re.DOTALL):
        return ONE_LINE, detail
    return UNCLEAR, detail


def classify_ok(r: Result, check: Callable[[], str | None] = lambda: None) -> tuple[str, str]:
    """A case that must succeed; ``check`` returns what is wrong with the result, or ``None``."""
    if (crash := _crashed(r)) is not None:
        return crash
    if r.rc != 0:
        return (TRACE if _is_traceback(r.out) else UNCLEAR), f"exit {r.rc}: {_last_line(r.out)}"
    problem = check()
    return (SILENT, problem) if problem else (CORRECT, _last_line(r.out))


def marker_guard(marker: Path, outcome: tuple[str, str]) -> tuple[str, str]:
    if marker.exists():
        return CODE, f"the payload ran ({marker.name} exists); then: {outcome[0]}: {outcome[1]}"
    return outcome


# --------------------------------------------------------------------------- fixtures


def snapshot(root: Path) -> dict[str, bytes | None]:
    """Every file's bytes and every directory (``None``) under ``root``."""
    out: dict[str, bytes | None] = {}
    for p in sorted(root.rglob("*")):
        rel = str(p.relative_to(root))
        if p.is_symlink():
            out[rel] = b"-> " + os.readlink(p).encode()
        elif p.is_dir():
            out[rel] = None
        else:
            out[rel] = p.read_bytes()
    return out


def snapshot_diff(before: dict, after: dict) -> list[str]:
    changed = [k for k in before if k in after and before[k] != after[k]]
    return (
        [f"-{k}" for k in before if k not in after]
        + [f"+{k}" for k in after if k not in before]
        + [f"~{k}" for k in changed]
    )


class LiveRun:
    """A real ``train.py`` run, frozen (SIGSTOP) while it holds its lock, with evaluation rows
    and logger rows past its last checkpoint: what a refused second run must leave alone."""

    def __init__(self, fx: Fixtures, root: Path) -> None:
        self.dir = root / "live-run"
        self.args = ["updates=1000000", "eval.every=2", "checkpoint.every=10", "log.every=1"]
        self.proc = subprocess.Popen(
            fx.train_cmd(self.dir, *self.args),
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env=_env(),
            start_new_session=True,
        )
        csv = self.dir / "eval.csv"
        t0 = time.time()
        self.last = None
        while time.time() - t0 < 300 and self.proc.poll() is None:
            rows = csv.read_text().splitlines()[1:] if csv.exists() else []
            updates = [int(row.split(",")[0]) for row in rows if row.split(",")[0].isdigit()]
            if updates and updates[-1] > 10 and updates[-1] % 10 in (2, 4):
                os.kill(self.proc.pid, signal.SIGSTOP)
                self.last = updates[-1]
                break
            time.sleep(0.02)
        if self.last is None:
            self.close()
            raise RuntimeError("the live run did not reach its second checkpoint window")

    def close(self) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.proc.pid, signal.SIGCONT)
            os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout=60)


class Fixtures:
    def __init__(self, work: Path, collect: bool = True) -> None:
        self.work = work
        self.data = work / "tiny-FetchReach"
        self._finished: Path | None = None
        self._live: LiveRun | None = None
        if not collect:  # --list: the cases' names only
            return
        r = py(
            f"""
            from torchrl_gofar.data import collect
            collect("FetchReach", "random", num_episodes=12, num_workers=0, seed=0,
                    path={str(self.data)!r}, progress=False)
            """
        )
        if r.rc:
            raise SystemExit("could not collect the battery's dataset:\n" + r.out)
        self.checksum = json.loads((self.data / "metadata.json").read_text())["checksum"]["value"]

    def train_cmd(self, run_dir: Path, *over: str) -> list[str]:
        return [
            PY,
            TRAIN,
            "task=FetchReach",
            f"dataset.path={self.data}",
            "updates=4",
            "batch_size=16",
            "eval.every=2",
            "eval.episodes=1",
            "eval.final_episodes=1",
            "checkpoint.every=2",
            "algorithm.hidden=[32,32]",
            "progress=false",
            f"run_dir={run_dir}",
            *over,
        ]

    def copy_data(self, work: Path, name: str) -> Path:
        dst = work / name
        shutil.copytree(self.data, dst)
        return dst

    def finished_run(self, work: Path, name: str = "run") -> Path:
        """A copy of one finished 4-update GoFAR run (its config.yaml naming the new place)."""
        import yaml

        if self._finished is None:
            ref = self.work / "reference-run"
            r = sh(self.train_cmd(ref))
            if r.rc:
                raise RuntimeError("the reference run failed:\n" + r.out[-2000:])
            self._finished = ref
        dst = work / name
        shutil.copytree(self._finished, dst, ignore=shutil.ignore_patterns(".lock"))
        saved = yaml.safe_load((dst / "config.yaml").read_text())
        (dst / "config.yaml").write_text(yaml.safe_dump({**saved, "run_dir": str(dst)}))
        return dst

    def unfinished_run(self, work: Path, name: str = "run") -> Path:
        """A finished run's copy without final.json: ``resume=true updates=6`` continues it."""
        run_dir = self.finished_run(work, name)
        (run_dir / "final.json").unlink()
        return run_dir

    def live(self) -> LiveRun:
        if self._live is None:
            self._live = LiveRun(self, self.work)
        return self._live

    def close(self) -> None:
        if self._live is not None:
            self._live.close()


def _mount_tmpfs(path: Path, size: str) -> bool:
    path.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        return False
    return (
        subprocess.run(
            ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True
        ).returncode
        == 0
    )


def _umount(path: Path) -> None:
    subprocess.run(["umount", "-l", str(path)], capture_output=True)


@contextlib.contextmanager
def read_only(path: Path) -> Iterator[bool]:
    """``path`` read-only: a read-only bind mount as root (who ignores modes), else ``chmod``;
    yields whether it worked."""
    if os.geteuid() != 0:
        modes = {p: p.stat().st_mode for p in (path, *path.rglob("*"))}
        for p, mode in modes.items():
            p.chmod(mode & ~0o222)
        try:
            yield True
        finally:
            for p, mode in modes.items():
                p.chmod(mode)
        return
    if subprocess.run(["mount", "--bind", str(path), str(path)], capture_output=True).returncode:
        yield False
        return
    try:
        ok = not subprocess.run(
            ["mount", "-o", "remount,bind,ro", str(path)], capture_output=True
        ).returncode
        yield ok
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


def _children_of(pid: int) -> list[int]:
    out = []
    for status in Path("/proc").glob("[0-9]*/status"):
        try:
            text = status.read_text()
        except OSError:
            continue
        for line in text.splitlines():
            if line.startswith("PPid:") and line.split()[1] == str(pid):
                out.append(int(status.parent.name))
    return out


def rewrite_metadata(path: Path, edit: Callable[[dict], None]) -> None:
    """Edit a dataset's ``metadata.json`` and recompute every checksum, as anyone can (they are
    not keyed). The digest code is the format's own, imported here without torch."""
    meta = json.loads((path / "metadata.json").read_text())
    edit(meta)
    for rel in meta.get("tree_files", {}):
        meta["tree_files"][rel] = hashlib.sha256((path / rel).read_bytes()).hexdigest()
    total = hashlib.sha256()
    for key in sorted(meta["tensors"]):
        info = meta["tensors"][key]
        total.update(f"{key}\n{info['dtype']}\n{list(info['shape'])}\n".encode())
        data = (path / info["file"]).read_bytes()
        total.update(data)
        info["sha256"] = hashlib.sha256(data).hexdigest()
    meta["checksum"]["value"] = total.hexdigest()
    meta.pop("metadata_sha256", None)
    body = json.dumps(meta, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    meta["metadata_sha256"] = hashlib.sha256(body.encode()).hexdigest()
    (path / "metadata.json").write_text(json.dumps(meta))


def zip_members(path: Path, members: list[tuple[str, int, bytes, int, int]]) -> None:
    """A zip file of ``(name, method, payload, uncompressed size, crc32)`` members, by hand
    (to store a deflate stream without inflating it first)."""
    body, central = bytearray(), bytearray()
    for name, method, payload, size, crc in members:
        raw, offset = name.encode(), len(body)
        fields = (method, 0, 0x21, crc, len(payload), size, len(raw))
        body += struct.pack("<IHHHHHIIIHH", 0x04034B50, 20, 0, *fields, 0) + raw + payload
        central += struct.pack(
            "<IHHHHHHIIIHHHHHII", 0x02014B50, 20, 20, 0, *fields, 0, 0, 0, 0, 0, offset
        )
        central += raw
    end = struct.pack(
        "<IHHHHIIH", 0x06054B50, 0, 0, len(members), len(members), len(central), len(body), 0
    )
    path.write_bytes(bytes(body + central + end))


def npy_member(name: str, array) -> tuple[str, int, bytes, int, int]:
    import numpy as np

    buf = io.BytesIO()
    np.save(buf, array)
    data = buf.getvalue()
    return name, 0, data, len(data), zlib.crc32(data)


def ogbench_arrays(m: int = 100):
    """FetchReach-shaped OGBench arrays: two trajectories of ``m / 2`` states."""
    import numpy as np

    rng = np.random.default_rng(0)
    terminals = np.zeros(m, np.float32)
    terminals[[m // 2 - 1, m - 1]] = 1
    return {
        "observations": rng.normal(size=(m, 10)).astype(np.float32),
        "actions": rng.uniform(-1, 1, size=(m, 4)).astype(np.float32),
        "terminals": terminals,
    }


LOAD_NPZ = """
    import resource
    from torchrl_gofar.data import load_ogbench_npz
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    try:
        load_ogbench_npz({path!r}, "FetchReach", achieved_goal_fn=lambda x: x[:, :3])
    finally:
        grew = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) // 1024
        print(f"PEAK +{{grew}} MB", file=sys.stderr)
"""


def _pickle_global(module: str, name: str) -> bytes:
    """STACK_GLOBAL of protocol 4 for ``module.name``."""
    return b"".join(b"\x8c" + bytes([len(s)]) + s.encode() for s in (module, name)) + b"\x93"


# --------------------------------------------------------------------------- slow refusal


def config_cases(fx: Fixtures) -> list[Case]:
    """Bad keys and values: one line naming the key, in under 5 s, before any data is touched."""
    bad = [
        ("device=foo", "device"),
        ("algorithm.divergence=foo", "divergence"),
        ("algorithm.divergence=1x:", "divergence"),
        ("algorithm.max_weight=-1", "max_weight"),
        ("algorithm.gamma=abc", "gamma"),
        ("algorithm.gamma=1.5", "gamma"),
        ("algorithm.gradient_penalty=-5", "gradient_penalty"),
        ("dataset.verify=maybe", "verify"),
        ("batch_size=1000000000", "batch_size"),
        ("batch_size=0", "batch_size"),
        ("algorithm.lr_actor=abc", "lr_actor"),
        ("algorithm.lr_actor=inf", "lr_actor"),
        ("algorithm.lr_actor=nan", "lr_actor"),
        ("algorithm.lr_critic=0", "lr_critic"),
        ("algorithm=nonexistent", "nonexistent"),
        ("task=FetchRun", "FetchRun"),
        ("updates=-1", "updates"),
        ("updates=abc", "updates"),
        ("seed=abc", "seed"),
        ("seeds=[0,0]", "seeds"),
        ("precision=fp16", "precision"),
        ("compile=maybe", "compile"),
        ("num_threads=0", "num_threads"),
        ("eval.episodes=0", "episodes"),
        ("eval.every=0", "every"),
        ("eval.episode=3", "eval.episode"),
        ("algorithm.tau=2", "tau"),
        ("algorithm.relabel_ratio=2", "relabel_ratio"),
        ("algorithm.hidden=[0]", "hidden"),
        ("+algorithm.bogus_key=1", "bogus_key"),
        ("checkpoint.every=-1", "checkpoint"),
        ("log.backend=foo", "backend"),
        ("lr_schedule=sometimes", "lr_schedule"),
        ("divergence_bound=-1", "divergence_bound"),
        ("resume=maybe", "resume"),
        ("dataset.path=/nonexistent/dataset", "nonexistent"),
        ("run_dir=/etc/passwd", "run_dir"),
    ]
    cases = []
    for override, mention in bad:

        def run(work: Path, override=override, mention=mention) -> tuple[str, str]:
            run_dir = work / "run"
            r = sh(fx.train_cmd(run_dir, override))
            category, detail = classify_error(r, mention)
            if category == ONE_LINE and (run_dir / "checkpoints").exists():
                return UNCLEAR, "refused only after training started: " + detail
            if category == ONE_LINE and r.seconds > FAST_S:
                return SLOW, f"{r.seconds:.1f} s: {detail}"
            return category, f"{r.seconds:.1f} s: {detail}"

        cases.append(Case(f"train {override}", "slow refusal", run))
    return cases


# --------------------------------------------------------------------------- run files


def _resume(fx: Fixtures, run_dir: Path, *over: str, **kw) -> Result:
    return sh(fx.train_cmd(run_dir, "resume=true", "updates=6", *over), **kw)


def run_file_cases(fx: Fixtures) -> list[Case]:
    cases = []

    def malicious_ckpt(work: Path):
        run_dir = fx.unfinished_run(work)
        marker = work / "payload-ran"
        r = py(
            f"""
            import os, torch
            class P:
                def __reduce__(self):
                    return (os.system, ("touch {marker}",))
            torch.save({{"update": 2, "p": P()}}, {str(run_dir / "checkpoints/last.pt")!r})
            """
        )
        assert r.rc == 0, r.out
        return marker_guard(marker, classify_error(_resume(fx, run_dir), r"last\.pt"))

    cases.append(
        Case(
            "resume from a checkpoint whose pickle runs os.system", "code execution", malicious_ckpt
        )
    )

    def damaged_ckpt(kind: str, mention: str = r"last\.pt"):
        def run(work: Path):
            run_dir = fx.unfinished_run(work)
            ckpt = run_dir / "checkpoints" / "last.pt"
            if kind == "truncated":
                ckpt.write_bytes(ckpt.read_bytes()[:200])
            elif kind == "random":
                ckpt.write_bytes(os.urandom(5000))
            elif kind == "link to config.yaml":
                ckpt.unlink()
                ckpt.symlink_to(run_dir / "config.yaml")
            elif kind == "link to /dev/zero":
                ckpt.unlink()
                ckpt.symlink_to("/dev/zero")
            elif kind == "dangling link":
                ckpt.unlink()
                ckpt.symlink_to(run_dir / "nothing-here.pt")
            elif kind == "directory":
                ckpt.unlink()
                ckpt.mkdir()
            else:  # a field edit, done with torch in a subprocess
                r = py(
                    f"""
                    import torch
                    p = {str(ckpt)!r}
                    s = torch.load(p, weights_only=True)
                    {kind}
                    torch.save(s, p)
                    """
                )
                assert r.rc == 0, r.out
            r = _resume(fx, run_dir, timeout=180)
            if r.rc == 0:
                said = [ln for ln in r.out.splitlines() if "checkpoint" in ln]
                return SILENT, "exit 0: " + (said[0] if said else _last_line(r.out))[:200]
            return classify_error(r, mention)

        return run

    for name, kind, mention, group in [
        ("truncated", "truncated", r"last\.pt", "tracebacks"),
        ("of random bytes", "random", r"last\.pt", "tracebacks"),
        ("without eval_rows", 'del s["eval_rows"]', r"last\.pt.*eval_rows", "tracebacks"),
        ("with eval_rows '3'", 's["eval_rows"] = "3"', r"last\.pt.*eval_rows", "tracebacks"),
        ("with eval_rows 1.5", 's["eval_rows"] = 1.5', r"last\.pt.*eval_rows", "tracebacks"),
        ("with wall_time_s nan", 's["wall_time_s"] = float("nan")', r"wall_time_s", "tracebacks"),
        ("holding a list", "s = [s]", r"last\.pt.*list", "tracebacks"),
        ("without its rng state", 'del s["rng"]', r"last\.pt.*rng", "tracebacks"),
        ("with update = -50", 's["update"] = -50', r"last\.pt.*update.*-50", "silent acceptance"),
        ("with update = True", 's["update"] = True', r"last\.pt.*update", "silent acceptance"),
        ("a symlink to config.yaml", "link to config.yaml", r"last\.pt.*link", "tracebacks"),
        ("a symlink to /dev/zero", "link to /dev/zero", r"last\.pt", "tracebacks"),
        ("a dangling symlink", "dangling link", r"last\.pt", "tracebacks"),
        ("a directory", "directory", r"last\.pt", "tracebacks"),
    ]:
        cases.append(Case(f"resume: last.pt {name}", group, damaged_ckpt(kind, mention)))

    def nan_dataset(work: Path):
        path = work / "nan-data"
        r = py(
            f"""
            from torchrl_gofar.data import EpisodicDataset
            d = EpisodicDataset.load({str(fx.data)!r})
            data = d.data.clone(); data["observation"][7, 2] = float("nan")
            EpisodicDataset(data, "FetchReach", allow_nonfinite=True).save(
                {str(path)!r}, allow_nonfinite=True)
            """
        )
        assert r.rc == 0, r.out
        run_dir = work / "run"
        r = sh(fx.train_cmd(run_dir, f"dataset.path={path}"))
        if (run_dir / "final.json").exists():
            return SILENT, "trained on NaN data"
        return classify_error(r, r"observation.*row 7")

    cases.append(
        Case("train on a dataset with one NaN observation", "silent acceptance", nan_dataset)
    )

    def diverging(algo: str, lr: str, *over: str, mention=r"diverg|not finite|non-finite|beyond"):
        def run(work: Path):
            run_dir = work / "run"
            lrs = {
                "gofar": ["lr_actor", "lr_critic", "lr_discriminator"],
                "gcsl": ["lr_actor"],
                "wgcsl": ["lr_actor", "lr_critic"],
            }[algo]
            r = sh(
                fx.train_cmd(
                    run_dir, f"algorithm={algo}", *(f"algorithm.{k}={lr}" for k in lrs), *over
                )
            )
            if (run_dir / "final.json").exists():
                return SILENT, f"final.json written by a diverged run: {_last_line(r.out)}"
            return classify_error(r, mention)

        return run

    cases.append(
        Case("a diverging GoFAR run (lr 1e30)", "silent acceptance", diverging("gofar", "1e30"))
    )
    long_windows = ["updates=200", "eval.every=1000", "log.every=1000", "checkpoint.every=1000"]
    cases.append(
        Case(
            "GCSL at lr 1e6 (weights grow, losses finite)",
            "silent acceptance",
            diverging("gcsl", "1e6", "updates=200", "eval.every=100", "checkpoint.every=100"),
        )
    )
    cases.append(
        Case(
            "GoFAR at every lr 1e6, log/eval/checkpoint windows longer than the run",
            "silent acceptance",
            diverging("gofar", "1e6", *long_windows),
        )
    )
    cases.append(
        Case(
            "GCSL at lr 1e6, windows longer than the run",
            "silent acceptance",
            diverging("gcsl", "1e6", *long_windows),
        )
    )
    cases.append(
        Case(
            "WGCSL at every lr 1e6, windows longer than the run",
            "silent acceptance",
            diverging("wgcsl", "1e6", *long_windows),
        )
    )

    def two_processes(work: Path):
        run_dir = work / "run"
        # resume=true on both: the same command started twice (a plain second start is
        # refused earlier, because the run directory already holds a run)
        cmd = fx.train_cmd(
            run_dir, "updates=100000", "eval.every=200", "checkpoint.every=200", "resume=true"
        )
        quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
        a = subprocess.Popen(cmd, cwd=ROOT, env=_env(), start_new_session=True, **quiet)
        try:
            t0 = time.time()
            while not (run_dir / "eval.csv").exists() and time.time() - t0 < 240:
                time.sleep(0.2)  # until the first process is training
            b = sh(cmd)
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(a.pid, signal.SIGTERM)
            a.wait(timeout=60)
        rows = (run_dir / "eval.csv").read_text().splitlines()[1:]
        updates = [row.split(",")[0] for row in rows]
        if len(updates) != len(set(updates)):
            return LOST, f"eval.csv rows {updates}"
        if b.rc == 0:
            return SILENT, "both processes trained"
        return classify_error(b, "being trained by pid")

    cases.append(Case("two train.py processes on one run_dir", "data loss", two_processes))

    def kill_before_checkpoint(work: Path):
        run_dir = work / "run"
        # evaluations at 2 and 4, first checkpoint at 6: killed after two evaluations
        cmd = fx.train_cmd(run_dir, "updates=8", "checkpoint.every=6")
        p = subprocess.Popen(cmd, cwd=ROOT, env=_env(), start_new_session=True)
        csv = run_dir / "eval.csv"
        t0 = time.time()
        while time.time() - t0 < 240 and p.poll() is None:
            if csv.exists() and len(csv.read_text().splitlines()) >= 3:
                break
            time.sleep(0.05)
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, signal.SIGKILL)
        p.wait()
        r = sh(cmd + ["resume=true"])
        if r.rc:
            return classify_error(r, "$^")
        updates = [row.split(",")[0] for row in csv.read_text().splitlines()[1:]]
        if len(updates) != len(set(updates)):
            return LOST, f"duplicated eval.csv rows {updates}"
        return CORRECT, f"eval.csv updates {updates}"

    cases.append(
        Case(
            "resume after kill -9 before the first checkpoint", "data loss", kill_before_checkpoint
        )
    )

    def full_disk_train(work: Path):
        disk = work / "disk"
        if not _mount_tmpfs(disk, "300k"):
            return SKIPPED, "needs root for a tmpfs"
        try:
            r = sh(fx.train_cmd(disk / "run", "algorithm.hidden=[256,256,256]"))
            return classify_error(r, r"disk full|no space")
        finally:
            _umount(disk)

    cases.append(Case("train.py with its run_dir on a full disk", "tracebacks", full_disk_train))

    def fsize_train(work: Path):
        return classify_error(
            sh(fx.train_cmd(work / "run"), fsize_kib=256), r"file-size limit|ulimit"
        )

    cases.append(Case("train.py under ulimit -f 256 (EFBIG)", "tracebacks", fsize_train))

    def fsize_resume(work: Path):
        run_dir = fx.unfinished_run(work)
        ckpt = run_dir / "checkpoints" / "last.pt"
        before = ckpt.read_bytes()
        r = _resume(fx, run_dir, fsize_kib=256)
        if ckpt.read_bytes() != before:
            return LOST, f"last.pt changed ({len(before)} -> {ckpt.stat().st_size} bytes)"
        return classify_error(r, r"file-size limit|ulimit")

    cases.append(
        Case("resume under ulimit -f 256: the checkpoint write fails", "data loss", fsize_resume)
    )

    def resume_more_threads(work: Path):
        run_dir = fx.finished_run(work)
        r = _resume(fx, run_dir, "num_threads=2")

        def check():
            final = json.loads((run_dir / "final.json").read_text())
            return None if final["updates"] == 6 else f"final.json says {final['updates']}"

        return classify_ok(r, check)

    cases.append(Case("resume with another num_threads", "data loss", resume_more_threads))

    def read_only_case(kind: str):
        def run(work: Path):
            if kind == "fresh":
                run_dir = work / "run"
                run_dir.mkdir()
                cmd = fx.train_cmd(run_dir)
            elif kind == "resume":
                run_dir = fx.unfinished_run(work)
                cmd = fx.train_cmd(run_dir, "resume=true", "updates=6")
            else:  # the re-run of a finished run (was Hydra's logging ValueError)
                run_dir = fx.finished_run(work)
                cmd = fx.train_cmd(run_dir)
            with read_only(run_dir) as ok:
                if not ok:
                    return SKIPPED, "cannot make a read-only mount here"
                r = sh(cmd)
            return classify_error(r, r"read-only")

        return run

    for kind, name in (
        ("fresh", "a fresh start"),
        ("resume", "a resume"),
        ("finished", "the re-run of a finished run"),
    ):
        cases.append(Case(f"read-only run_dir: {name}", "tracebacks", read_only_case(kind)))

    def config_yaml_case(text: str, mention: str):
        def run(work: Path):
            run_dir = fx.unfinished_run(work)
            marker = work / "payload-ran"
            (run_dir / "config.yaml").write_text(text.replace("MARKER", str(marker)))
            return marker_guard(marker, classify_error(_resume(fx, run_dir, timeout=180), mention))

        return run

    for name, text, mention in [
        (
            "a !!python/object/apply tag",
            "!!python/object/apply:os.system ['touch MARKER']\n",
            r"config\.yaml.*(plain YAML|readable)",
        ),
        ("malformed YAML", "algorithm: {name: gofar\n", r"config\.yaml"),
        ("a list", "- a list\n", r"config\.yaml.*mapping"),
        ("nested 100,000 deep", "[" * 100000 + "]" * 100000 + "\n", r"config\.yaml"),
    ]:
        group = "code execution" if "python" in name else "tracebacks"
        cases.append(
            Case(f"resume: config.yaml holding {name}", group, config_yaml_case(text, mention))
        )

    def run_dir_file(under: bool):
        def run(work: Path):
            afile = work / "afile"
            afile.write_text("x")
            target = afile / "sub" if under else afile
            r = sh(fx.train_cmd(target))
            if afile.read_text() != "x":
                return LOST, "the file was overwritten"
            return classify_error(r, r"run_dir.*(is a file|is under)")

        return run

    cases.append(Case("run_dir pointing to a file", "tracebacks", run_dir_file(False)))
    cases.append(Case("run_dir under a file", "tracebacks", run_dir_file(True)))

    def damaged_eval_csv(work: Path):
        run_dir = fx.unfinished_run(work)
        path = run_dir / "eval.csv"
        rows = path.read_text().splitlines()
        path.write_text("\n".join([rows[0], "two," + rows[1].split(",", 1)[1], *rows[2:]]) + "\n")
        return classify_error(_resume(fx, run_dir), r"eval\.csv.*two")

    cases.append(Case("resume: eval.csv with update 'two'", "tracebacks", damaged_eval_csv))
    return cases


# --------------------------------------------------------------------------- live runs


def live_run_cases(fx: Fixtures) -> list[Case]:
    """A second train.py (or Trainer) on a run that is training is refused by the lock, and
    changes no byte of the live run: its eval.csv and logger CSVs past the checkpoint, its
    .hydra/, its lock (the live run is frozen with SIGSTOP so that only the second one can
    write)."""
    cases = []

    def second(extra: list[str] | None, api: bool = False):
        def run(work: Path):
            live = fx.live()
            before = snapshot(live.dir)
            if api:
                r = py(
                    f"""
                    from torchrl_gofar.training import Trainer
                    cfg = {{"task": {{"name": "FetchReach"}},
                           "algorithm": {{"name": "gofar", "hidden": [32, 32]}},
                           "dataset": {{"path": {str(fx.data)!r}}}, "updates": 1000000,
                           "batch_size": 16, "eval": {{"every": 2, "episodes": 1,
                           "final_episodes": 1}}, "checkpoint": {{"every": 10}},
                           "log": {{"every": 1}}, "run_dir": {str(live.dir)!r},
                           "resume": True, "progress": False}}
                    Trainer(cfg, log=lambda *a: None).start()
                    """
                )
            else:
                r = sh(fx.train_cmd(live.dir, *live.args, *extra))
            diff = snapshot_diff(before, snapshot(live.dir))
            if diff:
                return LOST, f"changed in the live run: {diff[:6]}; then {_last_line(r.out)}"
            category, detail = classify_error(r, "being trained by pid")
            return category, f"(live run stopped after update {live.last}) {detail}"

        return run

    for name, extra in (
        ("a fresh start, the same command", []),
        ("a fresh start with seed=1", ["seed=1"]),
        ("resume=true", ["resume=true"]),
        ("resume=true with another updates", ["resume=true", "updates=50"]),
    ):
        cases.append(Case(f"live run: refused {name}", "data loss", second(extra)))
    cases.append(
        Case("live run: refused Trainer(resume=True).start()", "data loss", second(None, True))
    )
    return cases


# --------------------------------------------------------------------------- dataset directories


class _Touch:
    """A pickle payload: unpickling it creates ``marker`` (as ``os.system`` could run anything)."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _non_tensor_dataset(fx: Fixtures, work: Path, variant: str) -> tuple[Path, Path]:
    """A copy of the battery's dataset with a tensordict ``NonTensorData`` entry whose
    ``other.pickle`` creates a marker when unpickled, checksums recomputed (issue 34)."""
    import pickle

    path = fx.copy_data(work, "crafted")
    marker = work / "payload-ran"
    layout = path / "data" / "meta.json"
    entry = json.loads(layout.read_text())
    other = path / "data" / "other"
    if variant == "undeclared pickle":  # dropped in, metadata.json untouched
        (path / "data" / "other.pickle").write_bytes(pickle.dumps(_Touch(marker)))
        return path, marker
    if variant == "pickle as a layout file":
        (path / "data" / "x.pkl").write_bytes(pickle.dumps(_Touch(marker)))
        rewrite_metadata(path, lambda m: m["tree_files"].update({"data/x.pkl": ""}))
        return path, marker
    other.mkdir()
    if variant == "_is_non_tensor sub-tree":  # a plain sub-tree whose meta.json says non-tensor
        entry["other"] = {"type": "TensorDict"}
        (other / "meta.json").write_text(json.dumps({"_is_non_tensor": True}))
    else:
        entry["other"] = {"type": "NonTensorData"}
        (other / "meta.json").write_text(
            json.dumps(
                {"_type": "<class 'tensordict.tensorclass.NonTensorData'>", "_is_non_tensor": True}
            )
        )
        if variant != "NonTensorData (no pickle file)":
            (other / "other.pickle").write_bytes(pickle.dumps(_Touch(marker)))
    layout.write_text(json.dumps(entry))
    rewrite_metadata(path, lambda m: m["tree_files"].update({"data/other/meta.json": ""}))
    return path, marker


def dataset_cases(fx: Fixtures) -> list[Case]:
    cases = []

    def crafted(variant: str, how: str, mention: str):
        def run(work: Path):
            path, marker = _non_tensor_dataset(fx, work, variant)
            if how == "train.py":
                r = sh(fx.train_cmd(work / "run", f"dataset.path={path}"))
                raised = None
            else:
                verify = how != "load(verify=False)"
                r = py(
                    f"""
                    from torchrl_gofar.data import EpisodicDataset
                    EpisodicDataset.load({str(path)!r}, verify={verify})
                    """
                )
                raised = r"Dataset\w*Error"
            return marker_guard(marker, classify_error(r, mention, raised=raised))

        return run

    pickle_named = r"other\.pickle is a pickle file"
    for variant, how, mention in [
        ("NonTensorData + other.pickle", "load(verify=True)", pickle_named),
        ("NonTensorData + other.pickle", "load(verify=False)", pickle_named),
        ("NonTensorData + other.pickle", "train.py", pickle_named),
        ("NonTensorData (no pickle file)", "load(verify=True)", r"'other' is a 'NonTensorData'"),
        ("_is_non_tensor sub-tree", "load(verify=True)", r"_is_non_tensor"),
        ("undeclared pickle", "load(verify=True)", r"other\.pickle is a pickle"),
        ("pickle as a layout file", "load(verify=True)", r"x\.pkl as a layout file"),
    ]:
        name = f"dataset with a {variant} entry, checksums recomputed: {how}"
        if variant in ("undeclared pickle", "pickle as a layout file"):
            name = f"dataset with {'an' if variant[0] == 'u' else 'a'} {variant}: {how}"
        cases.append(Case(name, "code execution", crafted(variant, how, mention)))

    def edit_metadata(change: Callable[[dict], None], mention: str):
        def run(work: Path):
            path = fx.copy_data(work, "edited")
            meta_path = path / "metadata.json"
            meta = json.loads(meta_path.read_text())
            change(meta)
            meta_path.write_text(json.dumps(meta))
            return classify_error(sh(fx.train_cmd(work / "run", f"dataset.path={path}")), mention)

        return run

    def shape_abc(meta):
        first = sorted(meta["tensors"])[0]
        meta["tensors"][first]["shape"] = "abc"

    cases.append(
        Case(
            'metadata.json: a tensor\'s shape is "abc"',
            "tracebacks",
            edit_metadata(shape_abc, "metadata|shape"),
        )
    )
    cases.append(
        Case(
            "metadata.json: tensors is null",
            "tracebacks",
            edit_metadata(lambda m: m.__setitem__("tensors", None), "metadata|tensors"),
        )
    )

    def raw_metadata(text: str, mention: str, recompute: bool = False):
        def run(work: Path):
            path = fx.copy_data(work, "edited")
            if recompute:  # a crafted but self-consistent metadata.json
                rewrite_metadata(path, lambda m: m.update(json.loads(text)))
            else:
                (path / "metadata.json").write_text(text)
            r = py(
                f"""
                from torchrl_gofar.data import EpisodicDataset
                EpisodicDataset.load({str(path)!r})
                """
            )
            return classify_error(r, mention, raised=r"Dataset\w*Error")

        return run

    cases.append(
        Case(
            "metadata.json nested 100,000 deep",
            "signal crashes",
            raw_metadata("[" * 100000 + "]" * 100000, r"metadata\.json"),
        )
    )

    def deep_metadata_cli(work: Path):
        path = fx.copy_data(work, "edited")
        (path / "metadata.json").write_text("[" * 100000 + "]" * 100000)
        return classify_error(
            sh(fx.train_cmd(work / "run", f"dataset.path={path}")), r"metadata\.json"
        )

    cases.append(
        Case("metadata.json nested 100,000 deep: train.py", "signal crashes", deep_metadata_cli)
    )
    cases.append(
        Case(
            "metadata.json: num_transitions -1, checksums recomputed",
            "silent acceptance",
            raw_metadata('{"num_transitions": -1}', r"num_transitions", recompute=True),
        )
    )

    def deep_layout(work: Path):
        path = fx.copy_data(work, "edited")
        (path / "data" / "meta.json").write_text("[" * 100000 + "]" * 100000)
        rewrite_metadata(path, lambda m: None)
        r = py(
            f"""
            from torchrl_gofar.data import EpisodicDataset
            EpisodicDataset.load({str(path)!r})
            """
        )
        return classify_error(r, r"meta\.json", raised=r"Dataset\w*Error")

    cases.append(
        Case(
            "data/meta.json nested 100,000 deep, checksums recomputed",
            "signal crashes",
            deep_layout,
        )
    )

    def outside_file(work: Path):
        path = fx.copy_data(work, "edited")

        first = json.loads((path / "metadata.json").read_text())["tensors"]
        first = sorted(first.items())[0][1]
        outside = "../" * len(path.parts) + "etc/passwd"

        def edit(meta):
            for info in meta["tensors"].values():
                if info["file"] == first["file"]:
                    info["file"], info["shape"] = outside, [1]
                    info["dtype"] = "uint8"

        (path / first["file"]).unlink()  # so that only the outside file is left to refuse
        rewrite_metadata(path, edit)
        r = py(
            f"""
            from torchrl_gofar.data import EpisodicDataset
            EpisodicDataset.load({str(path)!r})
            """
        )
        return classify_error(r, r"outside", raised=r"Dataset\w*Error")

    cases.append(
        Case("metadata.json: a tensor file outside the dataset", "silent acceptance", outside_file)
    )

    def no_metadata(work: Path):
        path = fx.copy_data(work, "nometa")
        (path / "metadata.json").unlink()
        return classify_error(sh(fx.train_cmd(work / "run", f"dataset.path={path}")), "metadata")

    cases.append(Case("dataset without metadata.json", "tracebacks", no_metadata))

    def flipped_byte(work: Path):
        path = fx.copy_data(work, "flipped")
        f = sorted((path / "data").rglob("*.memmap"))[0]
        b = bytearray(f.read_bytes())
        b[len(b) // 2] ^= 0xFF
        f.write_bytes(bytes(b))
        return classify_error(sh(fx.train_cmd(work / "run", f"dataset.path={path}")), "checksum")

    cases.append(Case("dataset with one byte changed", "silent acceptance", flipped_byte))

    def truncated_tensor(verify: bool):
        def run(work: Path):
            path = fx.copy_data(work, "truncated")
            f = sorted((path / "data").rglob("*.memmap"))[0]
            f.write_bytes(f.read_bytes()[:100])
            r = sh(fx.train_cmd(work / "run", f"dataset.path={path}", f"dataset.verify={verify}"))
            return classify_error(r, "truncat|size|bytes")

        return run

    cases.append(
        Case("dataset with a truncated tensor file", "signal crashes", truncated_tensor(True))
    )
    cases.append(
        Case(
            "dataset with a truncated tensor file, dataset.verify=false",
            "signal crashes",
            truncated_tensor(False),
        )
    )

    def save_full_disk(work: Path):
        disk = work / "disk"
        if not _mount_tmpfs(disk, "1m"):
            return SKIPPED, "needs root for a tmpfs"
        try:
            r = py(
                f"""
                from torchrl_gofar.data import EpisodicDataset
                d = EpisodicDataset.load({str(fx.data)!r})
                big = EpisodicDataset.concat([d] * 40)
                big.save({str(disk / "big")!r})
                """
            )
            category, detail = classify_error(r, r"No space left|disk", raised="DatasetWriteError")
            if category == ONE_LINE and os.listdir(disk):
                return LEAK, f"left {os.listdir(disk)}"
            return category, detail
        finally:
            _umount(disk)

    cases.append(Case("EpisodicDataset.save onto a full disk", "signal crashes", save_full_disk))

    def save_fsize(overwrite: bool):
        def run(work: Path):
            path = work / "ds"
            if overwrite:
                shutil.copytree(fx.data, path)
            r = py(
                f"""
                from torchrl_gofar.data import EpisodicDataset
                d = EpisodicDataset.load({str(fx.data)!r})
                EpisodicDataset.concat([d] * 10).save({str(path)!r}, overwrite={overwrite})
                """,
                fsize_kib=64,
            )
            category, detail = classify_error(
                r, r"File too large|file-size limit", raised="DatasetWriteError"
            )
            left = [p for p in os.listdir(work) if p.startswith(".ds.")]
            if overwrite:
                meta = path / "metadata.json"
                if not meta.is_file() or fx.checksum not in meta.read_text():
                    return LOST, "the dataset that was there is gone or changed; " + detail
            if category == ONE_LINE and left:
                return LEAK, f"left {left}"
            return category, detail

        return run

    cases.append(
        Case("EpisodicDataset.save under ulimit -f 64 (EFBIG)", "tracebacks", save_fsize(False))
    )
    cases.append(
        Case(
            "EpisodicDataset.save(overwrite=True) under ulimit -f 64: the old dataset kept",
            "data loss",
            save_fsize(True),
        )
    )

    def save_read_only(work: Path):
        target = work / "ro"
        target.mkdir()
        with read_only(target) as ok:
            if not ok:
                return SKIPPED, "cannot make a read-only mount here"
            r = py(
                f"""
                from torchrl_gofar.data import EpisodicDataset
                EpisodicDataset.load({str(fx.data)!r}).save({str(target / "ds")!r})
                """
            )
        return classify_error(r, r"Read-only|read-only", raised=r"OSError|Dataset\w*Error")

    cases.append(
        Case("EpisodicDataset.save into a read-only directory", "tracebacks", save_read_only)
    )
    return cases


# --------------------------------------------------------------------------- interrupted saves

_KILLED_SAVE = """
    import os, signal
    import torchrl_gofar.data.dataset as dsm
    from torchrl_gofar.data import EpisodicDataset

    def die():
        os.kill(os.getpid(), signal.SIGKILL)

    d = EpisodicDataset.load({src!r})
    new = EpisodicDataset.concat([d, d])
    print("NEW", new.compute_checksum(), flush=True)
    where = {where!r}
    real_rename, real_remove_tree = os.rename, dsm._remove_tree

    def rename(a, b):
        if where == "before the rename" and ".partial-" in str(a):
            die()
        real_rename(a, b)
        if where == "between the renames" and ".old-" in str(b):
            die()

    os.rename = rename
    if where == "while writing":
        dsm._fsync_tree = lambda root: die()
    if where == "after the renames":
        dsm._remove_old = lambda old: die()
    if where == "inside the removal of the old copy":
        def remove_tree(p):
            if ".old-" in str(p):
                die()
            real_remove_tree(p)
        dsm._remove_tree = remove_tree
    new.save({path!r}, overwrite=True)
"""


def interrupted_save_cases(fx: Fixtures) -> list[Case]:
    """A save killed (SIGKILL) at each step of its replace, then a load, a training run or the
    next save: no copy may be lost, and a restore says so."""
    cases = []

    def killed(work: Path, where: str, first_save: bool = False) -> tuple[Path, str | None]:
        path = work / "ds"
        if not first_save:
            shutil.copytree(fx.data, path)
        r = py(_KILLED_SAVE.format(src=str(fx.data), path=str(path), where=where))
        if r.rc != -signal.SIGKILL:
            raise RuntimeError(f"the save was not killed {where}: exit {r.rc}: {r.out[-500:]}")
        found = re.search(r"NEW (\w+)", r.out)
        return path, found.group(1) if found else None

    def then_load(where: str, expect: str, first_save: bool = False):
        restores = where in ("between the renames", "before the rename")

        def run(work: Path):
            path, new = killed(work, where, first_save)
            want = fx.checksum if expect == "old" else new
            r = py(
                f"""
                from torchrl_gofar.data import EpisodicDataset
                print("LOADED", EpisodicDataset.load({str(path)!r}).checksum)
                """
            )
            if "no dataset at" in r.out or "FileNotFoundError" in r.out:
                return LOST, _last_line(r.out)
            if r.rc:
                return classify_error(r, "$^")
            got = re.search(r"LOADED (\w+)", r.out).group(1)
            if got != want:
                return LOST, f"loaded the {'new' if got == new else 'other'} copy, not the {expect}"
            if restores and "restored" not in r.out:
                return UNCLEAR, "restored without a word"
            return CORRECT, f"the {expect} dataset; " + (
                _last_line(re.sub(r"LOADED \w+", "", r.out)) if "restored" in r.out else ""
            )

        return run

    for where, expect in (
        ("while writing", "old"),
        ("between the renames", "old"),
        ("after the renames", "new"),
        ("inside the removal of the old copy", "new"),
    ):
        cases.append(
            Case(f"dataset save killed {where}, then a load", "data loss", then_load(where, expect))
        )
    cases.append(
        Case(
            "first dataset save killed before its rename, then a load",
            "data loss",
            then_load("before the rename", "new", first_save=True),
        )
    )

    def then_train(work: Path):
        path, _ = killed(work, "between the renames")
        run_dir = work / "run"
        r = sh(fx.train_cmd(run_dir, f"dataset.path={path}"))
        if "no dataset at" in r.out or "does not exist" in r.out:
            return LOST, _last_line(r.out)
        return classify_ok(
            r, lambda: None if (run_dir / "final.json").exists() else "no final.json"
        )

    cases.append(
        Case(
            "dataset save killed between the renames, then train.py on it", "data loss", then_train
        )
    )

    def then_save(where: str):
        def run(work: Path):
            path, _ = killed(work, where)
            r = py(
                f"""
                from torchrl_gofar.data import EpisodicDataset
                d = EpisodicDataset.load({str(fx.data)!r})
                EpisodicDataset.concat([d, d, d]).save({str(path)!r}, overwrite=True)
                """
            )

            def check():
                left = [p for p in os.listdir(work) if p.startswith(".ds.")]
                return f"left {left}" if left else None

            category, detail = classify_ok(r, check)
            return (LEAK if category == SILENT else category), detail

        return run

    for where in ("between the renames", "while writing", "after the renames"):
        cases.append(
            Case(f"dataset save killed {where}, then the next save", "data loss", then_save(where))
        )
    return cases


# --------------------------------------------------------------------------- collection


def collect_cases(fx: Fixtures) -> list[Case]:
    cases = []

    def collect_cmd(*args: str) -> list[str]:
        return [PY, "recipes/collect.py", *args]

    def damaged_shard(kind: str):
        def run(work: Path):
            out = work / "coll"
            args = collect_cmd(
                "--task",
                "FetchReach",
                "--episodes",
                "4",
                "--shard-episodes",
                "2",
                "--workers",
                "0",
                "--out",
                str(out),
            )
            shards = Path(f"{out}.shards")
            # a first collection interrupted after its shards were written
            r = py(
                f"""
                from torchrl_gofar.data import collect
                collect("FetchReach", "random", num_episodes=4, shard_episodes=2, num_workers=0,
                        seed=0, work_dir={str(shards)!r}, progress=False)
                """
            )
            assert r.rc == 0, r.out
            if kind == "shard":
                f = shards / "shard_000001.pt"
                f.write_bytes(f.read_bytes()[:100])
            else:
                (shards / "manifest.json").write_text('{"task": "Fetch')
            return classify_error(sh(args), "shard_000001|manifest.json")

        return run

    cases.append(
        Case("collect.py resuming from a truncated shard", "tracebacks", damaged_shard("shard"))
    )
    cases.append(
        Case(
            "collect.py resuming from a truncated manifest", "tracebacks", damaged_shard("manifest")
        )
    )

    def kill_collector(work: Path):
        p = subprocess.Popen(
            collect_cmd(
                "--task",
                "FetchPush",
                "--transitions",
                "200000",
                "--workers",
                "2",
                "--out",
                str(work / "killed"),
            ),
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env=_env(),
        )
        workers: list[int] = []
        t0 = time.time()
        while time.time() - t0 < 90 and len(workers) < 2:
            workers = [
                c
                for c in _children_of(p.pid)
                if Path(f"/proc/{c}/cmdline").exists()
                and b"multiprocessing" in Path(f"/proc/{c}/cmdline").read_bytes()
            ]
            time.sleep(0.5)
        p.send_signal(signal.SIGKILL)
        p.wait()
        killed = time.time()

        def alive_now() -> list[int]:
            out = []
            for w in workers:
                try:
                    if "zombie" not in Path(f"/proc/{w}/status").read_text():
                        out.append(w)
                except OSError:
                    pass
            return out

        # a worker still importing when its parent died exits once its initializer runs
        while alive_now() and time.time() - killed < 60:
            time.sleep(0.2)
        gone_after = time.time() - killed
        alive = alive_now()
        for w in alive:
            os.kill(w, signal.SIGKILL)
        if not workers:
            return SKIPPED, "no worker seen within 90 s"
        if alive:
            return LEAK, f"{len(alive)} of {len(workers)} workers alive 60 s after the kill"
        return CORRECT, f"{len(workers)} workers gone {gone_after:.1f} s after the kill"

    cases.append(Case("kill -9 of collect.py --workers 2", "data loss", kill_collector))

    def collect_full_disk(work: Path):
        disk = work / "disk"
        if not _mount_tmpfs(disk, "1m"):
            return SKIPPED, "needs root for a tmpfs"
        try:
            r = sh(
                collect_cmd(
                    "--task",
                    "FetchPush",
                    "--transitions",
                    "20000",
                    "--workers",
                    "1",
                    "--out",
                    str(disk / "push"),
                ),
                timeout=600,
            )
            category, detail = classify_error(r, r"No space left|disk full")
            left = [p for p in os.listdir(disk) if "partial" in p or p.endswith(".tmp")]
            if category == ONE_LINE and left:
                return LEAK, f"left {left}"
            return category, detail
        finally:
            _umount(disk)

    cases.append(Case("collect.py onto a full disk", "tracebacks", collect_full_disk))

    def collect_fsize(work: Path):
        r = sh(
            collect_cmd(
                "--task",
                "FetchReach",
                "--episodes",
                "40",
                "--workers",
                "0",
                "--out",
                str(work / "o"),
            ),
            fsize_kib=16,
        )
        return classify_error(r, r"file-size limit|File too large|ulimit")

    cases.append(Case("collect.py under ulimit -f 16 (EFBIG)", "tracebacks", collect_fsize))

    for args, mention in [
        (["--task", "FetchReach", "--transitions", "-5"], "transitions"),
        (
            [
                "--task",
                "FetchReach",
                "--transitions",
                "100",
                "--mixture",
                "expert=0.5",
                "random=0.6",
            ],
            "sum to 1",
        ),
        (["--task", "FetchRun", "--transitions", "100"], "FetchRun"),
        (["--task", "FetchReach", "--transitions", "100", "--policy", "/no/such.pt"], "policy"),
    ]:

        def run(work: Path, args=args, mention=mention):
            return classify_error(sh(collect_cmd(*args, "--out", str(work / "o"))), mention)

        cases.append(Case("collect.py " + " ".join(args), "tracebacks", run))

    def collect_existing(work: Path):
        before = snapshot(fx.data)
        r = sh(collect_cmd("--task", "FetchReach", "--transitions", "100", "--out", str(fx.data)))
        if snapshot(fx.data) != before:
            return LOST, "the existing dataset changed"
        return classify_error(r, "exists")

    cases.append(Case("collect.py --out onto an existing dataset", "data loss", collect_existing))

    def policy_ckpt(kind: str, mention: str):
        def run(work: Path):
            marker = work / "payload-ran"
            path = work / "policy.pt"
            if kind == "text":
                path.write_text("not a checkpoint\n")
            else:
                r = py(
                    f"""
                    import os, torch
                    class Payload:
                        def __reduce__(self):
                            return (os.system, ("touch {marker}",))
                    state = ({{"format": "torchrl_gofar.online_her", "actor": Payload()}}
                             if {kind == "crafted"} else {{"format": "something else"}})
                    torch.save(state, {str(path)!r})
                    """
                )
                assert r.rc == 0, r.out
            r = sh(
                collect_cmd(
                    "--task",
                    "FetchReach",
                    "--episodes",
                    "1",
                    "--workers",
                    "0",
                    "--policy",
                    str(path),
                    "--out",
                    str(work / "out"),
                )
            )
            outcome = classify_error(r, mention)
            if outcome[0] == ONE_LINE and "Weights only" in r.out:
                outcome = UNCLEAR, "torch.load's text: " + outcome[1]
            return marker_guard(marker, outcome)

        return run

    cases.append(
        Case(
            "collect.py --policy a crafted checkpoint (os.system payload)",
            "tracebacks",
            policy_ckpt("crafted", r"--policy .*could run code"),
        )
    )
    cases.append(
        Case(
            "collect.py --policy a checkpoint of another format",
            "tracebacks",
            policy_ckpt("foreign", r"--policy .*not a torchrl_gofar.online_her"),
        )
    )
    cases.append(
        Case(
            "collect.py --policy a text file",
            "tracebacks",
            policy_ckpt("text", r"--policy .*(truncated|damaged|not a usable)"),
        )
    )

    def one_episode(out: Path) -> list[str]:
        return collect_cmd(
            "--task", "FetchReach", "--episodes", "1", "--workers", "0", "--out", str(out)
        )

    def out_problem(kind: str):
        def run(work: Path):
            if kind == "under a file":
                (work / "afile").write_text("x")
                out = work / "afile" / "ds"
                r = sh(one_episode(out))
            else:
                ro = work / "ro"
                ro.mkdir()
                out = ro / "ds"
                with read_only(ro) as ok:
                    if not ok:
                        return SKIPPED, "cannot make a read-only mount here"
                    r = sh(one_episode(out))
            category, detail = classify_error(r, re.escape(str(out)))
            if category == ONE_LINE and ".shards" in r.out:
                return UNCLEAR, "names the internal .shards directory: " + detail
            return category, detail

        return run

    cases.append(
        Case(
            "collect.py --out under a file names the user's path",
            "new-user frictions",
            out_problem("under a file"),
        )
    )
    cases.append(
        Case(
            "collect.py --out in a read-only directory names the user's path",
            "new-user frictions",
            out_problem("read-only"),
        )
    )
    return cases


# --------------------------------------------------------------------------- importers

_MINARI = """
    import h5py, numpy as np, json, os
    from pathlib import Path
    root = Path({root!r}); (root / "data").mkdir(parents=True)
    h5 = root / "data" / "main_data.hdf5"
    L = 5
    with h5py.File(h5, "w") as f:
        ep = f.create_group("episode_0")
        obs = ep.create_group("observations")
        obs["observation"] = np.zeros((L + 1, 10), np.float32)
        obs["achieved_goal"] = np.zeros((L + 1, 3), np.float32)
        obs["desired_goal"] = np.zeros((L + 1, 3), np.float32)
        ep["actions"] = np.zeros((L, 4), np.float32)
        ep["rewards"] = np.zeros(L); ep["terminations"] = np.zeros(L, bool)
        ep["truncations"] = np.eye(1, L, L - 1, dtype=bool)[0]
        other = Path({root!r}) / "other.hdf5"
        with h5py.File(other, "w") as g:
            g["actions"] = np.full((L, 4), 0.5, np.float32)
            g.create_group("grp")["actions"] = np.full((L, 4), 0.5, np.float32)
        {mutation}
    (root / "data" / "metadata.json").write_text(json.dumps({{"total_episodes": 1}}))
    {post}
    from torchrl_gofar.data import load_minari
    load_minari(root, "FetchReach")
"""


def importer_cases(fx: Fixtures) -> list[Case]:
    cases = []
    mutations = {
        "an external link": (
            'del ep["actions"]; ep["actions"] = h5py.ExternalLink("/etc/passwd", "/x")',
            "",
            "external link",
            "silent acceptance",
        ),
        "external storage": (
            'del ep["actions"]; ep.create_dataset("actions", shape=(L, 4), dtype="f4", '
            'external=[("/etc/passwd", 0, L * 16)])',
            "",
            "external files",
            "silent acceptance",
        ),
        "10 TiB declared": (
            'del ep["actions"]; ep.create_dataset("actions", shape=(10**12, 4), dtype="f8", '
            'chunks=(1024, 4), compression="gzip")',
            "",
            "more than the file",
            "tracebacks",
        ),
        "actions a soft link to an external link into another file": (
            'f["ext"] = h5py.ExternalLink(str(other), "/actions"); del ep["actions"]; '
            'ep["actions"] = h5py.SoftLink("/ext")',
            "",
            "soft link.*external link",
            "silent acceptance",
        ),
        "actions a soft link through an external group": (
            'f["extgrp"] = h5py.ExternalLink(str(other), "/grp"); del ep["actions"]; '
            'ep["actions"] = h5py.SoftLink("/extgrp/actions")',
            "",
            "soft link.*external link",
            "silent acceptance",
        ),
        "actions a chain of soft links ending in an external link": (
            'f["a"] = h5py.SoftLink("/b"); f["b"] = h5py.ExternalLink(str(other), "/actions"); '
            'del ep["actions"]; ep["actions"] = h5py.SoftLink("/a")',
            "",
            "soft link.*external link",
            "silent acceptance",
        ),
        "a dangling soft link": (
            'del ep["actions"]; ep["actions"] = h5py.SoftLink("/nowhere")',
            "",
            "dangling|does not exist",
            "tracebacks",
        ),
        "a group that is its own child (a hard-link cycle)": (
            'ep["loop"] = ep',
            "",
            "deeper|nest|cycle",
            "signal crashes",
        ),
        "a truncated file": (
            "pass",
            "d = h5.read_bytes(); h5.write_bytes(d[: len(d) // 2])",
            "not a readable HDF5",
            "tracebacks",
        ),
        "a corrupted file (zeros after the superblock)": (
            "pass",
            "d = h5.read_bytes(); h5.write_bytes(d[:96] + bytes(len(d) - 96))",
            "not a readable HDF5",
            "tracebacks",
        ),
        "random bytes": (
            "pass",
            "h5.write_bytes(os.urandom(4096))",
            "not a readable HDF5|HDF5|signature",
            "tracebacks",
        ),
    }
    for name, (mutation, post, mention, group) in mutations.items():

        def run(work: Path, mutation=mutation, post=post, mention=mention):
            code = _MINARI.format(root=str(work / "minari"), mutation=mutation, post=post)
            return classify_error(py(code), mention, raised="DatasetError")

        cases.append(Case(f"load_minari: {name}", group, run))

    # ------------------------------------------------------------------ GoFAR pickles

    def load_pickle(data_code: str, mention: str, raised: str = "DatasetError", marker=None):
        def run(work: Path):
            path = work / "b.pkl"
            code = f"""
                import os, pickle, struct, resource
                import numpy as np
                data = {data_code}
                open({str(path)!r}, "wb").write(data)
                from torchrl_gofar.data import load_gofar_pickle
                before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
                try:
                    load_gofar_pickle({str(path)!r}, "FetchPush")
                finally:
                    grew = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) // 1024
                    print(f"PEAK +{{grew}} MB", file=sys.stderr)
            """
            r = py(code.replace("MARKER", str(work / "payload-ran")))
            outcome = classify_error(r, mention, raised=raised)
            peak = re.search(r"PEAK \+(\d+) MB", r.out)
            if outcome[0] == ONE_LINE and peak and int(peak.group(1)) > 256:
                return SILENT, f"refused after {peak.group(1)} MB of memory: " + outcome[1]
            return marker_guard(work / "payload-ran", outcome)

        return run

    g = _pickle_global
    gofar_pickles = [
        (
            "an os.system payload",
            "code execution",
            "pickle.dumps({'o': P()})",
            "forbidden global",
            "UnpicklingError",
        ),
        (
            "a protocol-0 __builtin__.eval payload",
            "code execution",
            'b"(dp0\\nS\'o\'\\np1\\nc__builtin__\\neval\\np2\\n(S\'open(\\"MARKER\\", \\"w\\")\'\\np3\\ntp4\\nRp5\\ns."',
            "forbidden global",
            "UnpicklingError",
        ),
        (
            "a tuple nested 200,000 deep as a dict key",
            "signal crashes",
            "b'\\x80\\x04}' + b')' + b'\\x85' * 200000 + b'Ns.'",
            "deeper than",
            "DatasetError",
        ),
        (
            "a list nested 200,000 deep",
            "signal crashes",
            "b'\\x80\\x04' + b']' * 200000 + b'a' * 199999 + b'.'",
            "deeper than",
            "DatasetError",
        ),
        (
            "an object array whose list is shorter than its shape",
            "signal crashes",
            "pickle.dumps(np.array([1, 2, 3], dtype=object), protocol=4)"
            ".replace(b'K\\x03\\x85', b'J\\x00\\x00\\x10\\x00\\x85')",
            "object",
            "DatasetError",
        ),
        (
            "bytearray(2**44) (40 bytes)",
            "tracebacks",
            f"b'\\x80\\x04' + {g('builtins', 'bytearray')!r} + b'\\x8a\\x06' + (2**44).to_bytes(6, 'little') + b'\\x85R.'",
            "bytearray",
            "DatasetError",
        ),
        (
            "numpy.ndarray((2**22, 2**22)): 128 TiB",
            "tracebacks",
            f"b'\\x80\\x04' + {g('numpy', 'ndarray')!r} + b'J\\x00\\x00\\x40\\x00' * 2 + b'\\x86\\x85R.'",
            "ndarray",
            "DatasetError",
        ),
        (
            "_reconstruct(ndarray, (2**22, 2**22), 'b'): 16 TiB",
            "tracebacks",
            f"b'\\x80\\x04' + {g('numpy._core.multiarray', '_reconstruct')!r} + "
            f"{g('numpy', 'ndarray')!r} + b'J\\x00\\x00\\x40\\x00' * 2 + b'\\x86C\\x01b\\x87R.'",
            "asks for|bytes",
            "DatasetError",
        ),
        (
            "a memo index of 2**32 - 1",
            "tracebacks",
            "b'\\x80\\x04Nr\\xff\\xff\\xff\\xff.'",
            "memo",
            "DatasetError",
        ),
        (
            "12 bytes declaring 10 TiB",
            "tracebacks",
            "b'\\x80\\x04\\x8e' + struct.pack('<Q', 10 * 2**40) + b'abc'",
            "refused before allocating",
            "DatasetError",
        ),
    ]
    for name, group, data_code, mention, raised in gofar_pickles:
        if "P()" in data_code:
            data_code = (
                "(lambda P: pickle.dumps({'o': P()}))(type('P', (), {'__reduce__': "
                "lambda self: (os.system, ('touch MARKER',))}))"
            )
        cases.append(
            Case(f"load_gofar_pickle: {name}", group, load_pickle(data_code, mention, raised))
        )

    def pickle_nan(work: Path):
        code = f"""
            import numpy as np, pickle
            rng = np.random.default_rng(0)
            buf = {{"o": rng.normal(size=(2, 51, 25)), "ag": rng.normal(size=(2, 51, 3)),
                    "g": rng.normal(size=(2, 50, 3)), "u": rng.uniform(-1, 1, (2, 50, 4))}}
            buf["o"][1, 3, 0] = np.nan
            open({str(work / "n.pkl")!r}, "wb").write(pickle.dumps(buf))
            from torchrl_gofar.data import load_gofar_pickle
            load_gofar_pickle({str(work / "n.pkl")!r}, "FetchPush")
        """
        return classify_error(py(code), "NaN or inf", raised="DatasetNonFiniteError")

    cases.append(Case("load_gofar_pickle: a NaN observation", "silent acceptance", pickle_nan))

    # ------------------------------------------------------------------ OGBench npz

    def npz_case(build: Callable[[Path], None], mention: str, marker: bool = False):
        def run(work: Path):
            path = work / "x.npz"
            build(path)
            r = py(LOAD_NPZ.format(path=str(path)))
            outcome = classify_error(r, mention, raised="DatasetError")
            peak = re.search(r"PEAK \+(\d+) MB", r.out)
            if outcome[0] == ONE_LINE and peak and int(peak.group(1)) > 256:
                outcome = SILENT, f"refused after {peak.group(1)} MB of memory: " + outcome[1]
            return marker_guard(work / "payload-ran", outcome) if marker else outcome

        return run

    def header(shape, descr="<f4") -> bytes:
        import numpy as np

        buf = io.BytesIO()
        np.lib.format.write_array_header_1_0(
            buf, {"descr": descr, "fortran_order": False, "shape": shape}
        )
        return buf.getvalue() + bytes(64)

    def npz_declared(raw_name: bool):
        def build(path: Path):
            fake = header((10**13, 1))  # 40 TB of float32
            name = "observations" if raw_name else "observations.npy"
            rest = {k: v for k, v in ogbench_arrays().items() if k != "observations"}
            zip_members(
                path,
                [(name, 0, fake, len(fake), zlib.crc32(fake))]
                + [npy_member(f"{k}.npy", v) for k, v in rest.items()],
            )

        return build

    def npz_bomb(path: Path):
        mib = 1 << 20
        deflate = zlib.compressobj(9, zlib.DEFLATED, -15)
        block = deflate.compress(bytes(mib)) + deflate.flush(zlib.Z_FULL_FLUSH)
        blocks, crc = 1280, 0
        for _ in range(blocks):
            crc = zlib.crc32(bytes(mib), crc)
        bomb = ("observations", 8, block * blocks + deflate.flush(), blocks * mib, crc)
        rest = {k: v for k, v in ogbench_arrays().items() if k != "observations"}
        zip_members(path, [bomb] + [npy_member(f"{k}.npy", v) for k, v in rest.items()])

    def npz_dtype(key: str, kind: str):
        def build(path: Path):
            import numpy as np

            arrays = ogbench_arrays()
            arrays[key] = arrays[key].astype(kind)
            np.savez(path, **arrays)

        return build

    def npz_object_payload(key: str):
        def build(path: Path):
            import numpy as np

            marker = path.parent / "payload-ran"
            arrays = ogbench_arrays()
            payload = np.empty(len(arrays["observations"]), dtype=object)
            payload[0] = _Touch(marker)
            arrays[key] = payload
            np.savez(path, **arrays)

        return build

    def npz_not_zip(path: Path):
        path.write_bytes(b"not a zip file")

    def npz_truncated(path: Path):
        import numpy as np

        np.savez(path, **ogbench_arrays())
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])

    for name, group, build, mention, marker in [
        ("an .npy header declaring 40 TB", "tracebacks", npz_declared(False), "declares", False),
        (
            "a raw member (no .npy) declaring 40 TB",
            "tracebacks",
            npz_declared(True),
            "declares",
            False,
        ),
        (
            "a 1.3 MB deflate bomb in a raw member (no .npy)",
            "silent acceptance",
            npz_bomb,
            "inflates to",
            False,
        ),
        (
            "unicode-string observations",
            "silent acceptance",
            npz_dtype("observations", "U32"),
            "unicode strings",
            False,
        ),
        (
            "byte-string actions",
            "silent acceptance",
            npz_dtype("actions", "S8"),
            "byte strings",
            False,
        ),
        (
            "object observations holding a pickle payload",
            "code execution",
            npz_object_payload("observations"),
            "Python objects|object",
            True,
        ),
        ("not a zip file", "tracebacks", npz_not_zip, "not a valid", False),
        ("a truncated file", "tracebacks", npz_truncated, "not a valid|truncat", False),
    ]:
        cases.append(Case(f"load_ogbench_npz: {name}", group, npz_case(build, mention, marker)))

    def npz_extra_payload(work: Path):
        """An object array with a pickle payload in a member the importer ignores (``qpos``):
        it must be neither unpickled nor a reason to fail."""
        import numpy as np

        path = work / "x.npz"
        arrays = ogbench_arrays()
        payload = np.empty(3, dtype=object)
        payload[0] = _Touch(work / "payload-ran")
        np.savez(path, **arrays, qpos=payload)
        r = py(LOAD_NPZ.format(path=str(path)))
        if (crash := _crashed(r)) is not None:
            return marker_guard(work / "payload-ran", crash)
        outcome = classify_ok(r) if r.rc == 0 else classify_error(r, "qpos", raised="DatasetError")
        return marker_guard(work / "payload-ran", outcome)

    cases.append(
        Case(
            "load_ogbench_npz: an ignored qpos member holding a pickle payload",
            "code execution",
            npz_extra_payload,
        )
    )
    return cases


# --------------------------------------------------------------------------- import-path plugins


def _user_package(root: Path, name: str, marker: Path | None = None, body: str = "") -> None:
    """``root/<name>/divs.py`` with ``SmoothTV`` (a Chi2 subclass); importing the package
    touches ``marker`` (an import's side effect, which a run directory must not trigger)."""
    pkg = root / name
    pkg.mkdir()
    (pkg / "__init__.py").write_text(f"open({str(marker)!r}, 'w').close()\n" if marker else "")
    (pkg / "divs.py").write_text(
        body or "from torchrl_gofar.divergences import Chi2\n\n\nclass SmoothTV(Chi2):\n    pass\n"
    )


def plugin_cases(fx: Fixtures) -> list[Case]:
    cases = []

    def not_a_divergence(path: str, group: str, leaves_dir: bool = False):
        def run(work: Path):
            tmp = work / "tmp"
            tmp.mkdir()
            r = sh(
                fx.train_cmd(work / "run", f"algorithm.divergence={path}"),
                env={"TMPDIR": str(tmp)},
            )
            made = [p.name for p in tmp.iterdir() if re.fullmatch(r"tmp\w{8}", p.name)]
            if leaves_dir and made:
                return CODE, f"{path} was called: it created {made}; then {_last_line(r.out)}"
            return classify_error(r, re.escape(path) + r".*not called|" + re.escape(path))

        return run

    for path, group, leaves in (
        ("tempfile:mkdtemp", "code execution", True),
        ("tempfile:TemporaryDirectory", "code execution", True),
        ("subprocess:Popen", "code execution", False),
        ("os:abort", "signal crashes", False),
        ("faulthandler:_sigsegv", "signal crashes", False),
        ("os:path.join", "tracebacks", False),
    ):
        cases.append(
            Case(f"train algorithm.divergence={path}", group, not_a_divergence(path, group, leaves))
        )

    def shared_run_dir(target: str, how: str):
        """A run directory from someone else: its config.yaml names an import path (a module
        whose import leaves a marker, or os:abort); the caller never named it."""

        def run(work: Path):
            import yaml

            marker = work / "imported"
            _user_package(work, "evilpkg", marker)
            run_dir = fx.unfinished_run(work)
            saved = yaml.safe_load((run_dir / "config.yaml").read_text())
            saved["algorithm"]["divergence"] = target
            (run_dir / "config.yaml").write_text(yaml.safe_dump(saved))
            if how == "resume":
                cmd = fx.train_cmd(run_dir, "resume=true", "updates=6")
                cmd[1] = TRAIN
                r = sh(cmd, cwd=work)
                raised = None
            else:
                r = py(
                    f"""
                    from torchrl_gofar.training import load_trained
                    with load_trained({str(run_dir)!r}) as t:
                        print("LOADED", t.update_count)
                    """,
                    cwd=work,
                )
                raised = r"RunError|ValueError|ConfigError"
            outcome = classify_error(
                r, r"import path|not imported|TRUSTED_IMPORTS|divergence", raised=raised
            )
            if marker.exists():
                return CODE, "the run directory's import path was imported; " + outcome[1]
            return outcome

        return run

    cases.append(
        Case(
            "resume: a run dir's config.yaml names an import path the command line does not",
            "code execution",
            shared_run_dir("evilpkg.divs:SmoothTV", "resume"),
        )
    )
    cases.append(
        Case(
            "load_trained: a run dir's config.yaml names an import path",
            "code execution",
            shared_run_dir("evilpkg.divs:SmoothTV", "load_trained"),
        )
    )
    cases.append(
        Case(
            "resume: a run dir's config.yaml names algorithm.divergence=os:abort",
            "signal crashes",
            shared_run_dir("os:abort", "resume"),
        )
    )

    # ------------------------------------------------------------------ a new user's plugin

    def users_package(how: str):
        def run(work: Path):
            _user_package(work, "mypkg")
            run_dir = work / "runs" / "r"
            over = "algorithm.divergence=mypkg.divs:SmoothTV"
            cmd = fx.train_cmd(run_dir, over)
            cmd[1] = TRAIN  # run from the user's directory, no PYTHONPATH
            env = {"PYTHONPATH": ""}
            r = sh(cmd, cwd=work, env=env)
            if how == "resume" and r.rc == 0:
                (run_dir / "final.json").unlink()
                r = sh([*cmd, "resume=true", "updates=6"], cwd=work, env=env)

            def check():
                final = run_dir / "final.json"
                return None if final.exists() else "no final.json"

            return classify_ok(r, check)

        return run

    cases.append(
        Case(
            "the docs' algorithm.divergence=mypkg.divs:SmoothTV run beside mypkg/",
            "new-user frictions",
            users_package("train"),
        )
    )
    cases.append(
        Case(
            "resume of a run with mypkg.divs:SmoothTV, beside mypkg/",
            "new-user frictions",
            users_package("resume"),
        )
    )

    def user_import_problem(kind: str, mention: str):
        def run(work: Path):
            if kind == "missing package":
                path = "nopkg.divs:SmoothTV"
            elif kind == "missing name":
                _user_package(work, "mypkg")
                path = "mypkg.divs:SmoothTVV"
            else:  # the user's module itself imports something missing
                _user_package(work, "mypkg", body="import numpyy\n")
                path = "mypkg.divs:SmoothTV"
            cmd = fx.train_cmd(work / "run", f"algorithm.divergence={path}")
            cmd[1] = TRAIN
            return classify_error(sh(cmd, cwd=work, env={"PYTHONPATH": ""}), mention)

        return run

    for kind, mention in (
        ("missing package", r"cannot import 'nopkg.divs'.*PYTHONPATH"),
        ("missing name", r"SmoothTVV"),
        ("a module importing a missing module", r"numpyy"),
    ):
        cases.append(
            Case(
                f"algorithm.divergence import path: {kind}",
                "new-user frictions",
                user_import_problem(kind, mention),
            )
        )

    def nearly_flat(work: Path):
        r = py(
            """
            from torchrl_gofar.divergences import Chi2, check_divergence
            class Residue(Chi2):
                def _f_star_prime(self, y):
                    return super()._f_star_prime(y) + 6e-8
            report = check_divergence(Residue(), raise_on_failure=False)
            print("FLAT", report.zero_weight_fraction, report.flat_below)
            """
        )

        def check():
            found = re.search(r"FLAT (\S+) (\S+)", r.out)
            if not found:
                return "no report"
            fraction, below = found.groups()
            if below == "None" or float(fraction) < 0.3:
                return f"reported no flat region (zero_weight_fraction {fraction})"
            return None

        return classify_ok(r, check)

    cases.append(
        Case(
            "check_divergence on a conjugate leaving 6e-8 on its flat part",
            "new-user frictions",
            nearly_flat,
        )
    )
    return cases


# --------------------------------------------------------------------------- library and recipes


def library_cases(fx: Fixtures) -> list[Case]:
    cases = []
    batch = f"""
        from torchrl_gofar.training import Trainer
        cfg = {{"task": {{"name": "FetchReach"}}, "algorithm": {{"name": ALGO, "hidden": [32]}},
                "dataset": {{"path": {str(fx.data)!r}}}, "batch_size": 16,
                "run_dir": RUN, "progress": False}}
        t = Trainer(cfg, log=lambda *a: None); t.start()
        b = t.stepper.sample()
        MUTATE
        t.algorithm.loss(b)
    """
    for algo in ("gofar", "wgcsl", "gcsl", "am"):

        def run(work: Path, algo=algo):
            code = batch.replace("ALGO", repr(algo)).replace("RUN", repr(str(work / "r")))
            return classify_error(
                py(code.replace("MUTATE", "b = b[:0]")), "batch is empty", raised="ValueError"
            )

        cases.append(Case(f"{algo} loss on an empty batch", "silent acceptance", run))
    for algo in ("ddpg", "iql", "cql"):

        def run(work: Path, algo=algo):
            code = batch.replace("ALGO", repr(algo)).replace("RUN", repr(str(work / "r")))
            return classify_error(
                py(code.replace("MUTATE", 'del b["next", "reward"]')),
                "lacks.*reward",
                raised="KeyError",
            )

        cases.append(Case(f"{algo} loss on a batch without ('next', 'reward')", "tracebacks", run))

    def nan_policy(work: Path):
        code = """
            import torch
            from tensordict.nn import TensorDictModule
            from torchrl_gofar import evaluate
            class Nan(torch.nn.Module):
                def forward(self, o, g):
                    return torch.full((*o.shape[:-1], 4), float("nan"))
            policy = TensorDictModule(Nan(), ["observation", "desired_goal"], ["action"])
            evaluate(policy, "FetchReach", episodes=1, num_envs=1, seed=0)
        """
        # cwd: MuJoCo writes MUJOCO_LOG.TXT about the unstable simulation there
        return classify_error(py(code, cwd=work), "non-finite", raised="ValueError")

    cases.append(Case("evaluate a policy that outputs NaN", "silent acceptance", nan_policy))

    def report_empty(work: Path):
        (work / "empty").mkdir()
        r = sh([PY, "recipes/report.py", str(work / "empty")])
        return classify_error(r, "no run|no final|found no")

    cases.append(Case("report.py on an empty directory", "silent acceptance", report_empty))

    def report_missing(work: Path):
        return classify_error(
            sh([PY, "recipes/report.py", str(work / "nope")]), "nope|exist|no such"
        )

    cases.append(Case("report.py on a missing directory", "tracebacks", report_missing))

    def report_damaged_final(work: Path):
        (work / "runs").mkdir()
        run_dir = fx.finished_run(work / "runs", "run")
        (run_dir / "final.json").write_text('{"metrics": ')
        r = sh([PY, "recipes/report.py", str(work / "runs")])
        if r.rc == 0 and "final.json" not in r.out:
            return SILENT, "exit 0, the damaged final.json not mentioned: " + _last_line(r.out)
        if r.rc == 0:
            return CORRECT, "reported, naming the damaged file: " + _last_line(r.out)
        return classify_error(r, r"final\.json")

    cases.append(
        Case("report.py on a run whose final.json is cut short", "tracebacks", report_damaged_final)
    )

    def sweep_bad_algorithm(work: Path):
        return classify_error(
            sh(
                [
                    PY,
                    "recipes/sweep.py",
                    "--algorithms",
                    "nonexistent",
                    "--root",
                    str(work / "s"),
                    "--dry-run",
                ]
            ),
            "nonexistent",
        )

    cases.append(
        Case("sweep.py --algorithms nonexistent", "silent acceptance", sweep_bad_algorithm)
    )

    def cfg_job(work: Path):
        r = sh([PY, "recipes/train.py", "--cfg", "job"])
        return classify_ok(r, lambda: None if "updates:" in r.out else "no config printed")

    cases.append(
        Case("train.py --cfg job (the README's config print)", "new-user frictions", cfg_job)
    )

    def slow_marker(work: Path):
        """Issue 34: the slowest tests (multi-process recipe and sweep runs) behind a marker
        that the default ``pytest -q`` deselects. (The 10-minute budget itself is not
        measured here: it needs an idle machine.)"""
        r = sh([PY, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider"], timeout=600)
        s = sh(
            [PY, "-m", "pytest", "--collect-only", "-q", "-m", "slow", "-p", "no:cacheprovider"],
            timeout=600,
        )

        def check():
            found = re.search(r"(\d+)/(\d+) tests collected \((\d+) deselected\)", r.out)
            slow = re.findall(r"^tests/\S+::\S+", s.out, re.MULTILINE)
            if not found or not slow:
                return "the default run deselects nothing: " + _last_line(r.out)
            if not any(re.search(r"sweep|recipe|train_cli|cli", t) for t in slow):
                return f"the slow selection holds no recipe or sweep run ({len(slow)} tests)"
            return None

        category, detail = classify_ok(r, check)
        found = re.search(r"\d+/\d+ tests collected \(\d+ deselected\)", r.out)
        return category, found.group(0) if found and category == CORRECT else detail

    cases.append(
        Case("pytest -q deselects the slow multi-process tests", "new-user frictions", slow_marker)
    )
    return cases


# --------------------------------------------------------------------------- driver


def all_cases(fx: Fixtures) -> list[Case]:
    return [
        *config_cases(fx),
        *run_file_cases(fx),
        *live_run_cases(fx),
        *dataset_cases(fx),
        *interrupted_save_cases(fx),
        *collect_cases(fx),
        *importer_cases(fx),
        *plugin_cases(fx),
        *library_cases(fx),
    ]


def report(cases: list[Case], seconds: float) -> str:
    """The counts per group and in total, as a markdown table (outcomes that occur)."""
    always = (CODE, SIGNAL, LOST, SILENT, TRACE, ONE_LINE, CORRECT)
    shown = [c for c in CATEGORIES if c in always or any(x.outcome[0] == c for x in cases)]
    failing = [c for c in CATEGORIES if c not in PASSES]
    lines = [
        f"{len(cases)} cases in {seconds:.0f} s (load: {os.getloadavg()[0]:.1f})",
        "",
        "| group | cases | " + " | ".join(shown) + " |",
        "|---|---:|" + "---:|" * len(shown),
    ]
    for group in [*GROUPS, "total"]:
        members = cases if group == "total" else [c for c in cases if c.group == group]
        if not members:
            continue
        counts = Counter(c.outcome[0] for c in members)
        name = f"**{group}**" if group == "total" else group
        lines.append(
            f"| {name} | {len(members)} | "
            + " | ".join(str(counts.get(c, 0)) for c in shown)
            + " |"
        )
    bad = [c for c in cases if c.outcome[0] in failing]
    lines += ["", f"failing: {len(bad)}"]
    lines += [f"- [{c.group}] {c.name}: {c.outcome[0]}: {c.outcome[1]}" for c in bad]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--only", nargs="+", default=None, help="run the cases whose name contains one of these"
    )
    parser.add_argument("--group", nargs="+", default=None, choices=list(GROUPS))
    parser.add_argument("--json", default=None, help="write every case's outcome here")
    parser.add_argument("--list", action="store_true", help="list the cases and exit")
    parser.add_argument("--keep", action="store_true", help="keep the work directory")
    args = parser.parse_args(argv)
    base = Path(tempfile.mkdtemp(prefix="battery_"))
    try:
        return _run(args, base)
    finally:
        if not args.keep:
            shutil.rmtree(base, ignore_errors=True)
        else:
            print(f"work directory kept: {base}")


def _run(args: argparse.Namespace, base: Path) -> int:
    t0 = time.perf_counter()
    fx = Fixtures(base, collect=not args.list)
    cases = all_cases(fx)
    if args.only:
        cases = [c for c in cases if any(o in c.name for o in args.only)]
    if args.group:
        cases = [c for c in cases if c.group in args.group]
    if args.list:
        for group in GROUPS:
            members = [c.name for c in cases if c.group == group]
            print(f"{group} ({len(members)}): {GROUPS[group]}")
            print("".join(f"  - {name}\n" for name in members), end="")
        print(f"{len(cases)} cases")
        return 0
    try:
        for i, case in enumerate(cases):
            work = base / f"case{i:03d}"
            work.mkdir()
            c0 = time.perf_counter()
            try:
                case.outcome = case.run(work)
            except Exception as err:  # the battery's own failure: shown, never counted as a pass
                case.outcome = (TRACE, f"battery error: {type(err).__name__}: {err}"[:300])
            case.seconds = time.perf_counter() - c0
            print(
                f"[{i + 1:3d}/{len(cases)}] {case.outcome[0]:<17} ({case.seconds:5.1f} s) "
                f"[{case.group}] {case.name}: {case.outcome[1]}",
                flush=True,
            )
            if not args.keep:
                shutil.rmtree(work, ignore_errors=True)
    finally:
        fx.close()
    print("\n" + report(cases, time.perf_counter() - t0))
    if args.json:
        Path(args.json).write_text(
            json.dumps(
                [
                    {
                        "name": c.name,
                        "group": c.group,
                        "outcome": c.outcome[0],
                        "detail": c.outcome[1],
                        "seconds": round(c.seconds, 1),
                    }
                    for c in cases
                ],
                indent=1,
            )
        )
    return 1 if any(c.outcome[0] not in PASSES for c in cases) else 0


if __name__ == "__main__":
    sys.exit(main())
