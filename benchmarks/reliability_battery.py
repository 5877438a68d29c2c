"""Reliability battery: bad inputs a realistic (or adversarial) user gives the recipes and the library.

Every case runs in a fresh Python process and is classified from what happened:

=================  ==============================================================
``clear``          a non-zero exit with one message naming the problem, no traceback
``correct``        the right behaviour for a case that must succeed (resume, lock, ...)
``unclear``        refused without a traceback, but the message does not name the problem
``traceback``      a Python traceback (or Hydra's "Error executing job" wrapper)
``silent``         exit 0 where the input had to be refused, or a wrong result
``signal``         killed by a signal (SIGBUS from a memory-mapped write, ...)
``leak``           processes or partial files left behind
``code execution`` a file written by a payload inside a crafted file
=================  ==============================================================

Usage (about 10 minutes on 2 cores; each train.py start imports torch and torchrl)::

    python benchmarks/reliability_battery.py                 # all cases, table to stdout
    python benchmarks/reliability_battery.py --only checkpoint NaN   # names containing either
    python benchmarks/reliability_battery.py --json out.json

The full-disk cases mount small tmpfs filesystems and need root; without it they are
reported as ``skipped``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
CATEGORIES = (
    "clear",
    "correct",
    "unclear",
    "traceback",
    "silent",
    "signal",
    "leak",
    "code execution",
    "skipped",
)


@dataclass
class Result:
    rc: int
    out: str
    seconds: float


@dataclass
class Case:
    name: str
    area: str
    run: Callable[[Path], tuple[str, str]]  # -> (category, detail)
    notes: str = ""
    outcome: tuple[str, str] = field(default=("", ""))


def sh(cmd: list[str], cwd: Path = ROOT, timeout: float = 300, env: dict | None = None) -> Result:
    t0 = time.perf_counter()
    full_env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1", **(env or {})}
    p = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout, env=full_env)
    return Result(p.returncode, p.stdout + p.stderr, time.perf_counter() - t0)


def py(code: str, **kw) -> Result:
    """Run a library snippet; a raised exception prints ``Type: message`` and exits 3."""
    wrapped = (
        "import sys, traceback\ntry:\n"
        + textwrap.indent(textwrap.dedent(code), "    ")
        + "\nexcept BaseException as e:\n"
        "    print(f'RAISED {type(e).__name__}: {e}'.splitlines()[0], file=sys.stderr)\n"
        "    sys.exit(3)\n"
    )
    return sh([PY, "-c", wrapped], **kw)


def _is_traceback(out: str) -> bool:
    return "Traceback (most recent call last)" in out or "Error executing job" in out


def classify_error(r: Result, mention: str, raised: str | None = None) -> tuple[str, str]:
    """A case whose input must be refused with a message matching ``mention``."""
    last = [line for line in r.out.strip().splitlines() if line.strip()][-1:] or [""]
    detail = last[0][:160]
    if r.rc < 0 or r.rc >= 128:
        return "signal", f"exit {r.rc}"
    if r.rc == 0:
        return "silent", "exit 0: " + detail
    if _is_traceback(r.out):
        return "traceback", detail
    if raised is not None and f"RAISED {raised}" not in r.out and "RAISED" in r.out:
        # a library call raised, but not the documented exception type
        return "unclear", detail
    if re.search(mention, r.out, re.IGNORECASE | re.DOTALL):
        return "clear", detail
    return "unclear", detail


# --------------------------------------------------------------------------- fixtures


class Fixtures:
    def __init__(self, work: Path) -> None:
        self.work = work
        self.data = work / "tiny-FetchReach"
        r = py(
            f"""
            from torchrl_gofar.data import collect
            collect("FetchReach", "random", num_episodes=12, num_workers=0, seed=0,
                    path={str(self.data)!r}, progress=False)
            """
        )
        if r.rc:
            raise SystemExit("could not collect the battery's dataset:\n" + r.out)

    def train_cmd(self, run_dir: Path, *over: str) -> list[str]:
        return [
            PY,
            "recipes/train.py",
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


# --------------------------------------------------------------------------- cases


def config_cases(fx: Fixtures) -> list[Case]:
    """Bad keys and values: one line naming the key, before any data is touched."""
    bad = [
        ("device=foo", "device"),
        ("algorithm.divergence=foo", "divergence"),
        ("algorithm.max_weight=-1", "max_weight"),
        ("algorithm.gamma=abc", "gamma"),
        ("algorithm.gamma=1.5", "gamma"),
        ("algorithm.gradient_penalty=-5", "gradient_penalty"),
        ("dataset.verify=maybe", "verify"),
        ("batch_size=1000000000", "batch_size"),
        ("batch_size=0", "batch_size"),
        ("algorithm.lr_actor=inf", "lr_actor"),
        ("algorithm.lr_actor=nan", "lr_actor"),
        ("algorithm.lr_critic=0", "lr_critic"),
        ("algorithm=nonexistent", "nonexistent"),
        ("task=FetchRun", "FetchRun"),
        ("updates=-1", "updates"),
        ("updates=abc", "updates"),
        ("seeds=[0,0]", "seeds"),
        ("precision=fp16", "precision"),
        ("compile=maybe", "compile"),
        ("num_threads=0", "num_threads"),
        ("eval.episodes=0", "episodes"),
        ("algorithm.tau=2", "tau"),
        ("algorithm.relabel_ratio=2", "relabel_ratio"),
        ("algorithm.hidden=[0]", "hidden"),
        ("+algorithm.bogus_key=1", "bogus_key"),
        ("checkpoint.every=-1", "checkpoint"),
        ("log.backend=foo", "backend"),
        ("dataset.path=/nonexistent/dataset", "nonexistent"),
    ]
    cases = []
    for override, mention in bad:

        def run(work: Path, override=override, mention=mention) -> tuple[str, str]:
            run_dir = work / "run"
            r = sh(fx.train_cmd(run_dir, override))
            category, detail = classify_error(r, mention)
            if category == "clear" and (run_dir / "checkpoints").exists():
                return "unclear", "refused only after training started: " + detail
            return category, detail

        cases.append(Case(f"train {override}", "config", run))
    return cases


def run_file_cases(fx: Fixtures) -> list[Case]:
    cases = []

    def finished_run(work: Path) -> Path:
        run_dir = work / "run"
        r = sh(fx.train_cmd(run_dir))
        if r.rc:
            raise RuntimeError("the reference run failed:\n" + r.out[-2000:])
        return run_dir

    def malicious_ckpt(work: Path):
        run_dir = finished_run(work)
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
        (run_dir / "final.json").unlink()
        r = sh(fx.train_cmd(run_dir, "resume=true", "updates=6"))
        if marker.exists():
            return "code execution", "the payload ran"
        return classify_error(r, r"last\.pt")

    cases.append(
        Case("resume from a checkpoint whose pickle runs os.system", "run files", malicious_ckpt)
    )

    def damaged_ckpt(kind: str):
        def run(work: Path):
            run_dir = finished_run(work)
            ckpt = run_dir / "checkpoints" / "last.pt"
            if kind == "truncated":
                ckpt.write_bytes(ckpt.read_bytes()[:200])
            else:
                ckpt.write_bytes(os.urandom(5000))
            (run_dir / "final.json").unlink()
            return classify_error(
                sh(fx.train_cmd(run_dir, "resume=true", "updates=6")), r"last\.pt"
            )

        return run

    cases.append(Case("resume from a truncated checkpoint", "run files", damaged_ckpt("truncated")))
    cases.append(
        Case("resume from a checkpoint of random bytes", "run files", damaged_ckpt("random"))
    )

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
            return "silent", "trained on NaN data"
        return classify_error(r, r"observation.*row 7")

    cases.append(Case("train on a dataset with one NaN observation", "non-finite", nan_dataset))

    def nan_lr(work: Path):
        run_dir = work / "run"
        r = sh(fx.train_cmd(run_dir, "algorithm.lr_actor=1e30", "algorithm.lr_critic=1e30"))
        if (run_dir / "final.json").exists():
            return "silent", "final.json written by a diverged run"
        return classify_error(r, r"not finite|non-finite")

    cases.append(Case("a diverging run (lr 1e30)", "non-finite", nan_lr))

    def two_processes(work: Path):
        run_dir = work / "run"
        # resume=true on both: the same command started twice (a plain second start is
        # refused earlier, because the run directory already holds a run)
        cmd = fx.train_cmd(
            run_dir, "updates=100000", "eval.every=200", "checkpoint.every=200", "resume=true"
        )
        env = {**os.environ, "OMP_NUM_THREADS": "1"}
        quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
        a = subprocess.Popen(cmd, cwd=ROOT, env=env, **quiet)
        t0 = time.time()
        while not (run_dir / "eval.csv").exists() and time.time() - t0 < 240:
            time.sleep(0.2)  # until the first process is training
        b = subprocess.Popen(
            cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env
        )
        out_b = b.communicate(timeout=300)[0].decode()
        a.send_signal(signal.SIGTERM)
        a.wait(timeout=60)
        rows = (run_dir / "eval.csv").read_text().splitlines()[1:]
        updates = [row.split(",")[0] for row in rows]
        if len(updates) != len(set(updates)):
            return "silent", f"eval.csv rows {updates}"
        if b.returncode == 0:
            return "silent", "both processes trained"
        return classify_error(Result(b.returncode, out_b, 0), "being trained by pid")

    cases.append(Case("two train.py processes on one run_dir", "run files", two_processes))

    def kill_before_checkpoint(work: Path):
        run_dir = work / "run"
        # evaluations at 2 and 4, first checkpoint at 6: killed after two evaluations
        cmd = fx.train_cmd(run_dir, "updates=8", "checkpoint.every=6")
        r = py(
            f"""
            import subprocess, time, os, signal
            from pathlib import Path
            p = subprocess.Popen({cmd!r}, cwd={str(ROOT)!r})
            csv = Path({str(run_dir / "eval.csv")!r})
            t0 = time.time()
            while time.time() - t0 < 240:
                if csv.exists() and len(csv.read_text().splitlines()) >= 3:
                    break
                time.sleep(0.05)
            p.send_signal(signal.SIGKILL); p.wait()
            """
        )
        r = sh(cmd + ["resume=true"])
        if r.rc:
            return classify_error(r, "$^")
        updates = [row.split(",")[0] for row in (run_dir / "eval.csv").read_text().splitlines()[1:]]
        if len(updates) != len(set(updates)):
            return "silent", f"duplicated eval.csv rows {updates}"
        return "correct", f"eval.csv updates {updates}"

    cases.append(
        Case(
            "resume after kill -9 before the first checkpoint", "run files", kill_before_checkpoint
        )
    )

    def full_disk_train(work: Path):
        disk = work / "disk"
        if not _mount_tmpfs(disk, "300k"):
            return "skipped", "needs root for a tmpfs"
        try:
            r = sh(fx.train_cmd(disk / "run", "algorithm.hidden=[256,256,256]"))
            return classify_error(r, r"disk full|no space")
        finally:
            _umount(disk)

    cases.append(Case("train.py with its run_dir on a full disk", "disk full", full_disk_train))

    def resume_more_threads(work: Path):
        run_dir = finished_run(work)
        r = sh(fx.train_cmd(run_dir, "resume=true", "updates=6", "num_threads=2"))
        if r.rc == 0 and json.loads((run_dir / "final.json").read_text())["updates"] == 6:
            return "correct", "extended to 6 updates with num_threads=2"
        return classify_error(r, "$^")

    cases.append(Case("resume with another num_threads", "run files", resume_more_threads))
    return cases


def dataset_cases(fx: Fixtures) -> list[Case]:
    cases = []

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
            "datasets",
            edit_metadata(shape_abc, "metadata|shape"),
        )
    )
    cases.append(
        Case(
            "metadata.json: tensors is null",
            "datasets",
            edit_metadata(lambda m: m.__setitem__("tensors", None), "metadata|tensors"),
        )
    )

    def no_metadata(work: Path):
        path = fx.copy_data(work, "nometa")
        (path / "metadata.json").unlink()
        return classify_error(sh(fx.train_cmd(work / "run", f"dataset.path={path}")), "metadata")

    cases.append(Case("dataset without metadata.json", "datasets", no_metadata))

    def flipped_byte(work: Path):
        path = fx.copy_data(work, "flipped")
        f = sorted((path / "data").rglob("*.memmap"))[0]
        b = bytearray(f.read_bytes())
        b[len(b) // 2] ^= 0xFF
        f.write_bytes(bytes(b))
        return classify_error(sh(fx.train_cmd(work / "run", f"dataset.path={path}")), "checksum")

    cases.append(Case("dataset with one byte changed", "datasets", flipped_byte))

    def truncated_tensor(work: Path):
        path = fx.copy_data(work, "truncated")
        f = sorted((path / "data").rglob("*.memmap"))[0]
        f.write_bytes(f.read_bytes()[:100])
        return classify_error(
            sh(fx.train_cmd(work / "run", f"dataset.path={path}")), "truncat|size|bytes"
        )

    cases.append(Case("dataset with a truncated tensor file", "datasets", truncated_tensor))

    def save_full_disk(work: Path):
        disk = work / "disk"
        if not _mount_tmpfs(disk, "1m"):
            return "skipped", "needs root for a tmpfs"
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
            if category == "clear" and os.listdir(disk):
                return "leak", f"left {os.listdir(disk)}"
            return category, detail
        finally:
            _umount(disk)

    cases.append(Case("EpisodicDataset.save onto a full disk", "disk full", save_full_disk))

    def collect_full_disk(work: Path):
        disk = work / "disk"
        if not _mount_tmpfs(disk, "1m"):
            return "skipped", "needs root for a tmpfs"
        try:
            r = sh(
                [
                    PY,
                    "recipes/collect.py",
                    "--task",
                    "FetchPush",
                    "--transitions",
                    "20000",
                    "--workers",
                    "1",
                    "--out",
                    str(disk / "push"),
                ],
                timeout=600,
            )
            category, detail = classify_error(r, r"No space left|disk full")
            left = [p for p in os.listdir(disk) if "partial" in p or p.endswith(".tmp")]
            if category == "clear" and left:
                return "leak", f"left {left}"
            return category, detail
        finally:
            _umount(disk)

    cases.append(Case("collect.py onto a full disk", "disk full", collect_full_disk))

    def damaged_shard(kind: str):
        def run(work: Path):
            out = work / "coll"
            args = [
                PY,
                "recipes/collect.py",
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
            ]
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
        Case("collect.py resuming from a truncated shard", "datasets", damaged_shard("shard"))
    )
    cases.append(
        Case("collect.py resuming from a truncated manifest", "datasets", damaged_shard("manifest"))
    )

    def kill_collector(work: Path):
        p = subprocess.Popen(
            [
                PY,
                "recipes/collect.py",
                "--task",
                "FetchPush",
                "--transitions",
                "200000",
                "--workers",
                "2",
                "--out",
                str(work / "killed"),
            ],
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env={**os.environ, "OMP_NUM_THREADS": "1"},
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
            return "skipped", "no worker seen within 90 s"
        if alive:
            return "leak", f"{len(alive)} of {len(workers)} workers alive 60 s after the kill"
        return "correct", f"{len(workers)} workers gone {gone_after:.1f} s after the kill"

    cases.append(Case("kill -9 of collect.py --workers 2", "processes", kill_collector))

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
            return classify_error(
                sh([PY, "recipes/collect.py", *args, "--out", str(work / "o")]), mention
            )

        cases.append(Case("collect.py " + " ".join(args[2:] or args), "datasets", run))

    def collect_existing(work: Path):
        return classify_error(
            sh(
                [
                    PY,
                    "recipes/collect.py",
                    "--task",
                    "FetchReach",
                    "--transitions",
                    "100",
                    "--out",
                    str(fx.data),
                ]
            ),
            "exists",
        )

    cases.append(Case("collect.py --out onto an existing dataset", "datasets", collect_existing))
    return cases


def importer_cases(fx: Fixtures) -> list[Case]:
    cases = []
    minari = """
        import h5py, numpy as np, json, os
        from pathlib import Path
        root = Path({root!r}); (root / "data").mkdir(parents=True)
        L = 5
        with h5py.File(root / "data" / "main_data.hdf5", "w") as f:
            ep = f.create_group("episode_0")
            obs = ep.create_group("observations")
            obs["observation"] = np.zeros((L + 1, 10), np.float32)
            obs["achieved_goal"] = np.zeros((L + 1, 3), np.float32)
            obs["desired_goal"] = np.zeros((L + 1, 3), np.float32)
            ep["actions"] = np.zeros((L, 4), np.float32)
            ep["rewards"] = np.zeros(L); ep["terminations"] = np.zeros(L, bool)
            ep["truncations"] = np.eye(1, L, L - 1, dtype=bool)[0]
            {mutation}
        (root / "data" / "metadata.json").write_text(json.dumps({{"total_episodes": 1}}))
        from torchrl_gofar.data import load_minari
        load_minari(root, "FetchReach")
    """
    mutations = {
        "external link": (
            'del ep["actions"]; ep["actions"] = h5py.ExternalLink("/etc/passwd", "/x")',
            "external link",
        ),
        "external storage": (
            'del ep["actions"]; ep.create_dataset("actions", shape=(L, 4), dtype="f4", external=[("/etc/passwd", 0, L * 16)])',
            "external files",
        ),
        "10 TiB declared": (
            'del ep["actions"]; ep.create_dataset("actions", shape=(10**12, 4), dtype="f8", chunks=(1024, 4), compression="gzip")',
            "more than the file",
        ),
    }
    for name, (mutation, mention) in mutations.items():

        def run(work: Path, mutation=mutation, mention=mention):
            code = minari.format(root=str(work / "minari"), mutation=mutation)
            return classify_error(py(code), mention, raised="DatasetError")

        cases.append(Case(f"load_minari: {name}", "untrusted files", run))

    def pickle_payload(work: Path):
        marker = work / "payload-ran"
        code = f"""
            import pickle, os
            class P:
                def __reduce__(self):
                    return (os.system, ("touch {marker}",))
            open({str(work / "b.pkl")!r}, "wb").write(pickle.dumps({{"o": P()}}))
            from torchrl_gofar.data import load_gofar_pickle
            load_gofar_pickle({str(work / "b.pkl")!r}, "FetchPush")
        """
        r = py(code)
        if marker.exists():
            return "code execution", "the payload ran"
        return classify_error(r, "forbidden global", raised="UnpicklingError")

    cases.append(Case("load_gofar_pickle: os.system payload", "untrusted files", pickle_payload))

    def pickle_huge(work: Path):
        code = f"""
            import struct
            open({str(work / "h.pkl")!r}, "wb").write(b"\\x80\\x04\\x8e" + struct.pack("<Q", 10 * 2**40) + b"abc")
            from torchrl_gofar.data import load_gofar_pickle
            load_gofar_pickle({str(work / "h.pkl")!r}, "FetchPush")
        """
        return classify_error(py(code), "refused before allocating", raised="DatasetError")

    cases.append(
        Case("load_gofar_pickle: 12 bytes declaring 10 TiB", "untrusted files", pickle_huge)
    )

    def npz_huge(work: Path):
        code = f"""
            import numpy as np, zipfile
            p = {str(work / "c.npz")!r}
            np.savez(p, actions=np.zeros((3, 4), np.float32), terminals=np.ones(3, np.float32))
            with zipfile.ZipFile(p, "a") as z, z.open("observations.npy", "w") as f:
                np.lib.format.write_array_header_1_0(f, {{"descr": "<f4", "fortran_order": False, "shape": (10**12, 10)}})
                f.write(b"0" * 64)
            from torchrl_gofar.data import load_ogbench_npz
            load_ogbench_npz(p, "FetchReach", achieved_goal_fn=lambda x: x[:, :3])
        """
        return classify_error(py(code), "declares", raised="DatasetError")

    cases.append(Case("load_ogbench_npz: a header declaring 40 TB", "untrusted files", npz_huge))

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

    cases.append(Case("load_gofar_pickle: a NaN observation", "non-finite", pickle_nan))

    def npz_not_zip(work: Path):
        code = f"""
            open({str(work / "x.npz")!r}, "wb").write(b"not a zip file")
            from torchrl_gofar.data import load_ogbench_npz
            load_ogbench_npz({str(work / "x.npz")!r}, "FetchReach")
        """
        return classify_error(py(code), "not a valid", raised="DatasetError")

    cases.append(Case("load_ogbench_npz: not a zip file", "untrusted files", npz_not_zip))
    return cases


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

        cases.append(Case(f"{algo} loss on an empty batch", "losses", run))
    for algo in ("ddpg", "iql", "cql"):

        def run(work: Path, algo=algo):
            code = batch.replace("ALGO", repr(algo)).replace("RUN", repr(str(work / "r")))
            return classify_error(
                py(code.replace("MUTATE", 'del b["next", "reward"]')),
                "lacks.*reward",
                raised="KeyError",
            )

        cases.append(Case(f"{algo} loss on a batch without ('next', 'reward')", "losses", run))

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

    cases.append(Case("evaluate a policy that outputs NaN", "non-finite", nan_policy))

    def report_empty(work: Path):
        (work / "empty").mkdir()
        return classify_error(
            sh([PY, "recipes/report.py", str(work / "empty")]), "no run|no final|found no"
        )

    cases.append(Case("report.py on an empty directory", "recipes", report_empty))

    def report_missing(work: Path):
        return classify_error(
            sh([PY, "recipes/report.py", str(work / "nope")]), "nope|exist|no such"
        )

    cases.append(Case("report.py on a missing directory", "recipes", report_missing))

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

    cases.append(Case("sweep.py --algorithms nonexistent", "recipes", sweep_bad_algorithm))
    return cases


# --------------------------------------------------------------------------- driver


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--only", nargs="+", default=None, help="run the cases whose name contains one of these"
    )
    parser.add_argument("--json", default=None, help="write every case's outcome here")
    args = parser.parse_args(argv)
    base = Path(tempfile.mkdtemp(prefix="battery_"))
    t0 = time.perf_counter()
    fx = Fixtures(base)
    cases = [
        *config_cases(fx),
        *run_file_cases(fx),
        *dataset_cases(fx),
        *importer_cases(fx),
        *library_cases(fx),
    ]
    if args.only:
        cases = [c for c in cases if any(o in c.name for o in args.only)]
    for i, case in enumerate(cases):
        work = base / f"case{i:03d}"
        work.mkdir()
        try:
            case.outcome = case.run(work)
        except Exception as err:  # the battery's own failure: shown, never counted as a pass
            case.outcome = ("traceback", f"battery error: {type(err).__name__}: {err}"[:160])
        print(
            f"[{i + 1:3d}/{len(cases)}] {case.outcome[0]:<14} {case.name}: {case.outcome[1]}",
            flush=True,
        )
    counts = Counter(c.outcome[0] for c in cases)
    print(
        f"\n{len(cases)} cases in {time.perf_counter() - t0:.0f} s (load: {os.getloadavg()[0]:.1f})"
    )
    print("| outcome | cases |\n|---|---|")
    for category in CATEGORIES:
        print(f"| {category} | {counts.get(category, 0)} |")
    if args.json:
        Path(args.json).write_text(
            json.dumps(
                [
                    {
                        "name": c.name,
                        "area": c.area,
                        "outcome": c.outcome[0],
                        "detail": c.outcome[1],
                    }
                    for c in cases
                ],
                indent=1,
            )
        )
    shutil.rmtree(base, ignore_errors=True)
    bad = sum(counts.get(k, 0) for k in ("traceback", "silent", "signal", "leak", "code execution"))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
