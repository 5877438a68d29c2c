"""Issue 34's run-file cases: plugins never call what they name, the lock comes before any
write, bad inputs are one line, a bad config value is refused before the heavy imports."""

from __future__ import annotations

import contextlib
import functools
import importlib.util
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
import torch
import yaml

from torchrl_gofar.divergences import (
    _REGISTRY,
    Chi2,
    FDivergence,
    check_divergence,
    get_divergence,
    resolve_import_path,
)
from torchrl_gofar.training import ConfigError, RunError, Trainer, resolve_config, train
from torchrl_gofar.training.checkpoints import CHECKPOINT, check_resumable
from torchrl_gofar.training.run_dir import (
    TRUSTED_IMPORTS_ENV,
    _load_yaml,
    hold_run_dir,
    lock_run_dir,
    release_run_dir,
    write_run_file,
)

ROOT = Path(__file__).resolve().parents[1]
TRAIN = ROOT / "recipes" / "train.py"


def tiny(cache: Path, run_dir: Path, **over) -> dict:
    cfg = {
        "algorithm": {"name": "gcsl", "hidden": [16]},
        "updates": 4,
        "batch_size": 16,
        "num_threads": 1,
        "dataset": {"transitions": 500, "cache_dir": str(cache)},
        "eval": {"every": 2, "episodes": 1, "final_episodes": 1, "num_envs": 1},
        "checkpoint": {"every": 2},
        "log": {"every": 1, "backend": "csv"},
        "run_dir": str(run_dir),
        "progress": False,
    }
    cfg.update(over)
    return cfg


def cli(cfg: dict) -> list[str]:
    """``recipes/train.py`` overrides for a ``tiny`` config."""
    return [
        f"algorithm={cfg['algorithm']['name']}",
        "algorithm.hidden=[16]",
        f"updates={cfg['updates']}",
        "batch_size=16",
        "num_threads=1",
        "dataset.transitions=500",
        f"dataset.cache_dir={cfg['dataset']['cache_dir']}",
        "eval.every=2",
        "eval.episodes=1",
        "eval.final_episodes=1",
        "eval.num_envs=1",
        "checkpoint.every=2",
        "log.every=1",
        f"run_dir={cfg['run_dir']}",
        "progress=false",
    ]


def run(args: list[str], cwd: Path = ROOT, timeout: int = 300) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run(
        [sys.executable, *args], cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env
    )


def one_line_error(done: subprocess.CompletedProcess) -> str:
    """The single ``error: ...`` line a refused command prints (no traceback)."""
    assert done.returncode == 1, (done.returncode, done.stderr[-2000:])
    assert "Traceback" not in done.stderr, done.stderr[-2000:]
    lines = [ln for ln in done.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), done.stderr
    return lines[0]


@pytest.fixture
def clean_registry():
    before = dict(_REGISTRY)
    yield
    _REGISTRY.clear()
    _REGISTRY.update(before)


# ------------------------------------------------------------------ import-path plugins


def test_an_import_path_that_is_not_a_divergence_is_never_called(
    tmp_path, monkeypatch, clean_registry
):
    """Was: ``tempfile:mkdtemp`` created a directory, ``os:abort`` killed the process."""
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    calls = []
    monkeypatch.setattr(os, "abort", lambda: calls.append("abort"))
    for path in ("tempfile:mkdtemp", "os:abort", "json:JSONDecoder", "os:path.join"):
        with pytest.raises(ValueError, match="not a subclass or instance of FDivergence") as err:
            get_divergence(path)
        assert "\n" not in str(err.value) and path in str(err.value)
        with pytest.raises(ConfigError, match=r"^gofar\.divergence: .*not called"):
            resolve_config({"algorithm": {"name": "gofar", "divergence": path}})
    assert list(tmp_path.iterdir()) == [] and calls == []
    with pytest.raises(ValueError, match="no FDivergence named 'nothing'"):
        get_divergence("os:nothing")
    with pytest.raises(ValueError, match="spelled 'package.module:ClassName'"):
        resolve_import_path("os:abort()")


def test_an_import_path_may_name_a_subclass_an_instance_or_a_partial(
    tmp_path, monkeypatch, clean_registry
):
    (tmp_path / "user_divs.py").write_text(
        "import functools\n"
        "from torchrl_gofar.divergences import Chi2\n"
        "class Half(Chi2):\n"
        "    pass\n"
        "class Box:\n"
        "    Inner = Half\n"
        "HALF = Half(form='paper')\n"
        "PAPER = functools.partial(Chi2, form='paper')\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    assert type(get_divergence("user_divs:Half")).__name__ == "Half"
    assert type(get_divergence("user_divs:Box.Inner")).__name__ == "Half"
    instance = get_divergence("user_divs:HALF")
    assert instance.form == "paper" and get_divergence("user_divs:HALF") is instance
    assert get_divergence("user_divs:PAPER").form == "paper"
    with pytest.raises(ValueError, match="takes no arguments"):
        get_divergence("user_divs:HALF", max_ratio=3.0)
    assert isinstance(resolve_import_path("user_divs:PAPER"), functools.partial)


def _user_package(root: Path, marker: Path | None = None) -> None:
    """``root/mypkg/divs.py`` with ``SmoothTV``; importing it touches ``marker``."""
    pkg = root / "mypkg"
    pkg.mkdir()
    touch = f"open({str(marker)!r}, 'w').close()\n" if marker else ""
    (pkg / "__init__.py").write_text(touch)
    (pkg / "divs.py").write_text(
        "from torchrl_gofar.divergences import Chi2\n\nclass SmoothTV(Chi2):\n    pass\n"
    )


def test_an_import_path_resolves_from_the_working_directory(tmp_path, monkeypatch, clean_registry):
    """The docs' command run beside ``mypkg/`` (no ``PYTHONPATH=.``); otherwise the error
    says how."""
    _user_package(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", os.getcwd())])
    monkeypatch.delitem(sys.modules, "mypkg", raising=False)
    monkeypatch.chdir(tmp_path)
    assert type(get_divergence("mypkg.divs:SmoothTV")).__name__ == "SmoothTV"
    assert sys.path[-1] == str(tmp_path)  # appended: it never shadows an installed package
    with pytest.raises(ValueError, match=r"cannot import 'nopkg\.divs'.*PYTHONPATH"):
        get_divergence("nopkg.divs:X")


def test_a_run_directorys_import_path_is_imported_only_when_the_caller_names_it(
    tmp_path, monkeypatch, cache
):
    marker = tmp_path / "imported"
    _user_package(tmp_path, marker)
    monkeypatch.syspath_prepend(str(tmp_path))
    run_dir = tmp_path / "shared-run"
    run_dir.mkdir()
    saved = {
        **tiny(cache, run_dir),
        "algorithm": {"name": "gofar", "divergence": "mypkg.divs:SmoothTV"},
    }
    (run_dir / "config.yaml").write_text(yaml.safe_dump(saved))
    monkeypatch.delenv(TRUSTED_IMPORTS_ENV, raising=False)
    with pytest.raises(RunError, match=r"names the import path algorithm\.divergence=") as err:
        _load_yaml(run_dir / "config.yaml")  # what load_trained(run_dir) reads
    assert "\n" not in str(err.value) and TRUSTED_IMPORTS_ENV in str(err.value)
    # a resume that does not name it is refused before anything imports it
    resumed = resolve_config({**tiny(cache, run_dir), "resume": True})
    with pytest.raises(RunError, match="not imported from a run directory"):
        check_resumable(resumed, run_dir)
    assert not marker.exists()
    assert _load_yaml(run_dir / "config.yaml", given=saved)["algorithm"]["name"] == "gofar"
    monkeypatch.setenv(TRUSTED_IMPORTS_ENV, "other:X, mypkg.divs:SmoothTV")
    assert _load_yaml(run_dir / "config.yaml")["algorithm"]["divergence"] == "mypkg.divs:SmoothTV"


def test_the_recipe_refuses_a_non_divergence_and_finds_the_users_package(tmp_path, cache):
    """``os:abort`` is one line (was SIGABRT); ``mypkg`` beside the user trains (was
    ``No module named 'mypkg'`` without ``PYTHONPATH=.``)."""
    _user_package(tmp_path)
    cfg = tiny(cache, tmp_path / "runs" / "r", updates=2, algorithm={"name": "gofar"})
    done = run([str(TRAIN), *cli(cfg), "algorithm.divergence=os:abort"], cwd=tmp_path)
    assert "os:abort" in one_line_error(done) and not (tmp_path / "runs").exists()
    done = run([str(TRAIN), *cli(cfg), "algorithm.divergence=mypkg.divs:SmoothTV"], cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "GoFAR on FetchReach" in done.stdout


# ------------------------------------------------------------------ divergences


class _Cube(FDivergence):
    """A user's divergence whose conjugate is ``max(y, 0)^3`` (no clamping of its own)."""

    def _f(self, x):
        return 2 * (x / 3) ** 1.5

    def _f_star(self, y):
        return y.clamp(min=0) ** 3

    def _f_star_prime(self, y):
        return 3 * y.clamp(min=0) ** 2


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_the_base_class_saturates_a_users_conjugate_and_its_gradient(dtype):
    """Was: ``u**3`` overflowed at 1e30 and clamping the value gave a NaN gradient."""
    big = torch.finfo(dtype).max
    y = torch.tensor([-1e30, -1.0, 0.5, 2.0, 1e30, big], dtype=dtype, requires_grad=True)
    div = _Cube()
    value = div.f_star(y)
    (grad,) = torch.autograd.grad(value.sum(), y)
    assert bool(torch.isfinite(value).all() and torch.isfinite(grad).all())
    inside = torch.tensor([0.0, 0.0, 0.125, 8.0], dtype=dtype)
    assert torch.equal(value[:4].detach(), inside)  # exact where nothing overflows
    assert torch.equal(grad[:4], torch.tensor([0.0, 0.0, 0.75, 12.0], dtype=dtype))
    assert value[-1] == big and grad[-1] == big  # saturated value and slope
    assert bool((div.f_star_prime(y) >= 0).all())


def test_check_divergence_counts_a_nearly_flat_conjugate_as_flat():
    """Was: only exact zeros counted, so 6e-8 on the flat part read as 'no flat region'."""

    class Residue(Chi2):
        def _f_star_prime(self, y):
            return super()._f_star_prime(y) + 6e-8

    report = check_divergence(Residue(), raise_on_failure=False)
    assert report.zero_weight_fraction == pytest.approx(3 / 7, abs=0.01)
    assert -1.05 < report.flat_below <= -1.0
    assert check_divergence(Residue(), raise_on_failure=False, zero_tol=0).flat_below is None


def test_check_divergence_names_the_term_and_the_input():
    """Was: 'non-finite or negative values for finite residuals' and nothing else."""

    class NanGradient(Chi2):
        def _f_star(self, y):
            return super()._f_star(y) + 0 * torch.sqrt(y.abs())  # d/dy at 0: 0 * inf

    class Negative(Chi2):
        def _f_star_prime(self, y):
            return y + 1

    nan = check_divergence(NanGradient(), raise_on_failure=False).failures
    assert "the gradient of f*(y) is nan at y = 0 (float32)" in nan
    negative = check_divergence(Negative(), raise_on_failure=False).failures
    assert "f*'(y) is negative (-3.403e+38) at y = -3.403e+38 (float32)" in negative


# ------------------------------------------------------------------ the run directory's lock


def _snapshot(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


@contextlib.contextmanager
def _locked_by_another_process(run_dir: Path):
    code = (
        "import fcntl, os, sys, time\n"
        "f = open(sys.argv[1], 'a+'); fcntl.flock(f, fcntl.LOCK_EX)\n"
        "f.seek(0); f.truncate(); f.write(f'pid {os.getpid()} on test\\n'); f.flush()\n"
        "print('locked', flush=True); time.sleep(600)\n"
    )
    holder = subprocess.Popen(
        [sys.executable, "-c", code, str(run_dir / ".lock")], stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        yield holder.pid
    finally:
        holder.kill()
        holder.wait()


def test_a_refused_start_or_resume_changes_no_byte_of_a_live_run(cache, tmp_path):
    """Was: a refused resume cut the live run's eval.csv and logger CSVs back, and a refused
    fresh start rewrote its .hydra/overrides.yaml (Hydra wrote before the lock)."""
    run_dir = tmp_path / "live"
    cfg = tiny(cache, run_dir)
    train(cfg, log=lambda *_: None)
    cfg["updates"] = 8
    # the live run is past its checkpoint (update 4): rows a resume would cut
    eval_csv = run_dir / "eval.csv"
    eval_csv.write_text(
        eval_csv.read_text() + eval_csv.read_text().splitlines()[-1].replace("4,", "5,", 1) + "\n"
    )
    for log in (run_dir / "logs" / "scalars").glob("**/*.csv"):
        log.write_text(log.read_text() + "5,0.5\n")
    (run_dir / ".hydra").mkdir()
    (run_dir / ".hydra" / "overrides.yaml").write_text("- seed=0\n")
    with _locked_by_another_process(run_dir) as pid:
        before = _snapshot(run_dir)
        assert {"eval.csv", "config.yaml", str(CHECKPOINT)} <= set(before)
        assert any(name.startswith("logs/scalars/") for name in before)
        for extra in ([], ["resume=true"], ["seed=1"]):
            error = one_line_error(run([str(TRAIN), *cli(cfg), *extra]))
            assert f"is being trained by pid {pid} on test" in error
        with pytest.raises(RunError, match=f"being trained by pid {pid}"):
            Trainer({**cfg, "resume": True}, log=lambda *_: None).start()
        assert _snapshot(run_dir) == before


def test_the_lock_is_handed_to_the_run_and_refuses_a_second_one(tmp_path):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    claimed = []
    held = hold_run_dir(run_dir, on_claim=claimed.append)
    assert hold_run_dir(run_dir) is held  # holding twice is one hold
    write_run_file(run_dir, ".hydra/overrides.yaml", "- seed=0\n")
    assert lock_run_dir(run_dir) is held and claimed == [run_dir]  # handed over, once
    with pytest.raises(RunError, match="is being trained by pid"):
        lock_run_dir(run_dir)  # a second run in this process
    with pytest.raises(RunError, match="is being trained by pid"):
        hold_run_dir(run_dir)
    release_run_dir([run_dir])  # claimed: not released by the recipe's clean-up
    assert not held.closed
    held.close()
    assert lock_run_dir(run_dir) is not held  # free again once closed
    with pytest.raises(RunError, match="not locked by this process"):
        write_run_file(tmp_path, "x.txt", "")


# ------------------------------------------------------------------ one line, not a traceback


@pytest.fixture(scope="module")
def trained(cache, tmp_path_factory) -> dict:
    run_dir = tmp_path_factory.mktemp("trained") / "run"
    cfg = tiny(cache, run_dir)
    train(cfg, log=lambda *_: None)
    return cfg


def _copy(cfg: dict, dest: Path) -> dict:
    """A copy of the trained run at ``dest`` (its config.yaml names the new place), to resume."""
    shutil.copytree(cfg["run_dir"], dest)
    saved = yaml.safe_load((dest / "config.yaml").read_text())
    (dest / "config.yaml").write_text(yaml.safe_dump({**saved, "run_dir": str(dest)}))
    return {**cfg, "run_dir": str(dest), "updates": 6, "resume": True}


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        ("no eval_rows", "it has no 'eval_rows'"),
        ("eval_rows '3'", "'eval_rows' must be an integer >= 0, got '3'"),
        ("update -50", "'update' must be an integer >= 0, got -50"),
        ("wall_time_s nan", "'wall_time_s' must be a finite number >= 0, got nan"),
        ("a list", "it holds a list, not a mapping"),
        ("a link to config.yaml", "(a link to "),
    ],
)
def test_a_checkpoint_with_bad_fields_is_one_line_naming_the_file_and_key(
    trained, tmp_path, damage, message
):
    """Was: KeyError / ValueError tracebacks, IndexError for a symlink, and a resume 'at
    update -50'."""
    cfg = _copy(trained, tmp_path / "run")
    ckpt = Path(cfg["run_dir"]) / CHECKPOINT
    state = torch.load(ckpt, weights_only=True)
    if damage == "no eval_rows":
        del state["eval_rows"]
    elif damage == "eval_rows '3'":
        state["eval_rows"] = "3"
    elif damage == "update -50":
        state["update"] = -50
    elif damage == "wall_time_s nan":
        state["wall_time_s"] = float("nan")
    elif damage == "a list":
        state = [state]
    if damage.startswith("a link"):
        ckpt.unlink()
        ckpt.symlink_to(Path(cfg["run_dir"]) / "config.yaml")
    else:
        torch.save(state, ckpt)
    with pytest.raises(RunError) as err:
        Trainer(cfg, log=lambda *_: None).run()
    text = str(err.value)
    assert message in text and str(ckpt) in text and "\n" not in text


def test_a_run_config_with_a_python_tag_is_one_line_and_runs_nothing(trained, tmp_path):
    cfg = _copy(trained, tmp_path / "run")
    marker = tmp_path / "ran"
    saved = Path(cfg["run_dir"]) / "config.yaml"
    saved.write_text(f"!!python/object/apply:os.system ['touch {marker}']\n")
    with pytest.raises(RunError, match=r"is not a readable run config \(only plain YAML") as err:
        Trainer(cfg, log=lambda *_: None)
    assert "\n" not in str(err.value) and str(saved) in str(err.value) and not marker.exists()
    saved.write_text("- a list\n")
    with pytest.raises(RunError, match="is not a run config: a mapping, got list"):
        Trainer(cfg, log=lambda *_: None)


def test_a_damaged_eval_csv_is_one_line(trained, tmp_path):
    cfg = _copy(trained, tmp_path / "run")
    path = Path(cfg["run_dir"]) / "eval.csv"
    rows = path.read_text().splitlines()
    path.write_text("\n".join([rows[0], "two," + rows[1].split(",", 1)[1], *rows[2:]]) + "\n")
    with pytest.raises(RunError, match=r"eval\.csv, line 2: update='two' is not a number"):
        Trainer(cfg, log=lambda *_: None).run()


def test_run_dir_pointing_to_a_file_is_one_line(tmp_path, cache):
    """Was: Hydra's FileExistsError traceback."""
    afile = tmp_path / "afile"
    afile.write_text("x")
    for run_dir, where in ((afile, "is a file"), (afile / "sub", "is under")):
        error = one_line_error(run([str(TRAIN), f"run_dir={run_dir}"]))
        assert f"run_dir={str(run_dir)!r} {where}" in error
        with pytest.raises(RunError, match=where):
            Trainer(tiny(cache, run_dir), log=lambda *_: None)
    assert afile.read_text() == "x"


@contextlib.contextmanager
def _read_only(path: Path):
    """``path`` read-only: a read-only bind mount as root (who ignores modes), else chmod."""
    if os.geteuid() != 0:
        modes = {p: p.stat().st_mode for p in (path, *path.rglob("*"))}
        for p in modes:
            p.chmod(modes[p] & ~0o222)
        try:
            yield
        finally:
            for p, mode in modes.items():
                p.chmod(mode)
        return
    bind = subprocess.run(["mount", "--bind", str(path), str(path)], capture_output=True)
    if bind.returncode != 0:
        pytest.skip(f"cannot make a read-only mount here: {bind.stderr.decode().strip()}")
    try:
        subprocess.run(["mount", "-o", "remount,bind,ro", str(path)], check=True)
        yield
    finally:
        subprocess.run(["umount", str(path)], check=True)


def test_a_read_only_run_dir_is_said_to_be_read_only(trained, tmp_path):
    """Was: an OSError traceback, and for a finished run's re-run Hydra's logging
    ValueError."""
    cfg = _copy(trained, tmp_path / "run")
    finished = [str(TRAIN), *cli({**cfg, "updates": 4})]
    assert run(finished).returncode == 0  # the same finished run: reported
    with _read_only(Path(cfg["run_dir"])):
        assert "is read-only" in one_line_error(run(finished))
        with pytest.raises(RunError, match="is read-only") as err:
            Trainer(cfg, log=lambda *_: None).run()
        assert "\n" not in str(err.value)


def _collect_recipe():
    spec = importlib.util.spec_from_file_location("collect_recipe", ROOT / "recipes/collect.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_collect_policy_on_a_crafted_checkpoint_is_our_one_line(tmp_path, capsys):
    """Was: torch.load's multi-paragraph text."""
    marker = tmp_path / "ran"

    class Payload:
        def __reduce__(self):
            return (marker.touch, ())

    crafted, empty = tmp_path / "crafted.pt", tmp_path / "empty.pt"
    torch.save({"format": "torchrl_gofar.online_her", "actor": Payload()}, crafted)
    torch.save({"format": "something else"}, empty)
    collect = _collect_recipe()
    args = ["--task", "FetchReach", "--episodes", "1", "--workers", "0"]
    for path, why in ((crafted, "could run code"), (empty, "not a torchrl_gofar.online_her")):
        with pytest.raises(SystemExit) as err:
            collect.main([*args, "--policy", str(path), "--out", str(tmp_path / "out")])
        text = str(err.value.code)
        assert text.startswith(f"error: --policy {path} is not a usable checkpoint") and why in text
        assert "\n" not in text and "Weights only" not in text
    assert not marker.exists() and not (tmp_path / "out").exists()


# ------------------------------------------------------------------ refused before the heavy imports


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("batch_size=0", "error: batch_size must be an integer >= 1, got 0."),
        ("algorithm.lr_actor=abc", "error: gofar.lr_actor must be a positive finite number"),
        ("algorithm.divergence=1x:", "error: gofar.divergence must be a registered f-divergence"),
        ("dataset.path=/no/such/dataset", "error: dataset.path '/no/such/dataset' does not exist"),
        ("+algorithm.lr_typo=1", "error: Unknown gofar option(s) ['lr_typo']"),
        ("eval.episode=3", "Could not override 'eval.episode'"),  # Hydra's own checks
        ("algorithm=sac", "Could not find 'algorithm/sac'"),
        ("task=FetchJump", "Could not find 'task/FetchJump'"),
    ],
)
def test_a_bad_value_is_refused_before_torch_is_imported(tmp_path, override, message):
    """Was: ~50-60 s on the loaded machine, everything imported first."""
    done = run(["-X", "importtime", str(TRAIN), override, f"run_dir={tmp_path / 'r'}"])
    assert done.returncode == 1 and message in done.stderr, done.stderr[-2000:]
    imported = {ln.rsplit("|", 1)[-1].strip() for ln in done.stderr.splitlines() if "|" in ln}
    assert "torch" not in imported and "torchrl" not in imported
    assert not (tmp_path / "r").exists()


def test_the_schema_imports_without_torch_and_agrees_with_the_code():
    code = (
        "import sys; import torchrl_gofar.training.schema, torchrl_gofar.training.defaults; "
        "print(sorted(m for m in ('torch', 'torchrl', 'tensordict') if m in sys.modules))"
    )
    assert run(["-c", code]).stdout.strip() == "[]"
    import torchrl_gofar.training as training
    from torchrl_gofar.objectives.variants import GOFAR_VARIANTS
    from torchrl_gofar.training import schema, update_step

    assert schema.GOFAR_VARIANT_NAMES == tuple(GOFAR_VARIANTS)
    assert update_step.PRECISIONS is schema.PRECISIONS  # one source
    assert sorted(training.__all__) == sorted(training._WHERE)
    assert all(getattr(training, name) is not None for name in training.__all__)


def test_a_sweep_leaves_a_live_run_alone(tmp_path):
    """Was: a second sweep appended its command and the refused train.py's output to the
    live run's stdout.log."""
    spec = importlib.util.spec_from_file_location("sweep_recipe", ROOT / "recipes/sweep.py")
    sweep = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(sweep)
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "stdout.log").write_text("the live run's output\n")
    with _locked_by_another_process(run_dir):
        before = _snapshot(run_dir)
        assert sweep.run_one([run_dir], [sys.executable, "-c", "raise SystemExit(0)"])[1] == 1
        assert _snapshot(run_dir) == before
    assert sweep.run_one([run_dir], [sys.executable, "-c", "print('ran')"])[1] == 0
    assert (run_dir / "stdout.log").read_text().endswith("ran\n")


def test_a_file_size_limit_is_named_as_such(tmp_path):
    """Was: ``is the disk full?`` (torch's writer) for a write refused by ``ulimit -f``."""
    import resource

    from torchrl_gofar.training.checkpoints import write_checkpoint
    from torchrl_gofar.training.run_dir import _atomic_write_text

    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (64 * 1024, hard))
    try:
        with pytest.raises(RunError, match=r"the file-size limit \(ulimit -f: 65536 bytes\)"):
            write_checkpoint(tmp_path / "checkpoints" / "last.pt", {"w": torch.zeros(50_000)})
        with pytest.raises(RunError, match=r"exceeds the file-size limit \(ulimit -f\)"):
            _atomic_write_text(tmp_path / "eval.csv", "x" * 100_000)
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
    assert not list(tmp_path.rglob("*.pt")) and not (tmp_path / "eval.csv").exists()


def test_every_test_listed_as_slow_exists():
    """``tests/conftest.py``'s ``SLOW`` names tests by id: a renamed test must not silently
    rejoin the default run."""
    import ast

    from conftest import SLOW

    for test_id in SLOW:
        path, _, name = test_id.partition("::")
        assert (ROOT / path).is_file(), test_id
        if name:
            tree = ast.parse((ROOT / path).read_text())
            names = {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)}
            assert name in names, test_id


def test_files_nested_past_the_recursion_limit_are_one_line_errors(tmp_path):
    """Were: RecursionError tracebacks (a 100,000-deep config.yaml on resume; metadata.json)."""
    from torchrl_gofar.data import DatasetError, EpisodicDataset

    deep = tmp_path / "config.yaml"
    deep.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(RunError, match="nested deeper than Python's recursion limit"):
        _load_yaml(deep)
    ds = tmp_path / "ds"
    ds.mkdir()
    (ds / "metadata.json").write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(DatasetError, match="nested deeper"):
        EpisodicDataset.load(ds)


def test_a_checkpoint_that_is_a_dangling_link_is_not_taken_for_no_checkpoint(cache, tmp_path):
    """Was: resume=true on a last.pt linking to nothing (an unmounted disk) started over."""
    run = tmp_path / "run"
    train(tiny(cache, run), log=lambda *_: None)
    ckpt = run / CHECKPOINT
    ckpt.unlink()
    ckpt.symlink_to(tmp_path / "gone" / "last.pt")
    with pytest.raises(RunError, match="symbolic link .* does not exist"):
        Trainer(tiny(cache, run, resume=True, updates=6), log=lambda *_: None).run()
    assert (run / "eval.csv").exists() and ckpt.is_symlink()  # nothing restarted


def test_a_dataset_path_a_killed_save_left_restorable_is_not_refused_early(tmp_path):
    """Was: train.py said the dataset did not exist, where the load would have restored it."""
    from torchrl_gofar.training.defaults import recipe_defaults
    from torchrl_gofar.training.schema import check_recipe_config

    cfg = recipe_defaults()
    cfg["run_dir"] = str(tmp_path / "run")
    cfg["dataset"] = {**cfg["dataset"], "path": str(tmp_path / "ds")}
    with pytest.raises(ConfigError, match="does not exist"):
        check_recipe_config(cfg)
    (tmp_path / ".ds.old-123-0123456789ab").mkdir()  # the copy a killed save moved aside
    check_recipe_config(cfg)


def test_bad_values_that_needed_torch_are_refused_before_it(tmp_path):
    """Were 5.6-7.7 s each (checked after torch loaded): device, divergence, batch size."""
    for over, message in (
        ("device=foo", "device must be a torch device"),
        ("algorithm.divergence=klx", "is not a built-in f-divergence"),
    ):
        line = one_line_error(run([str(TRAIN), over, f"run_dir={tmp_path / 'r'}"]))
        assert message in line
