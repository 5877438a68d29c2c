"""Untrusted data: a dataset directory, a GoFAR pickle, an OGBench npz or a Minari file that was
crafted (or damaged) is refused with one line naming the file, before anything is deserialised
or allocated: no code runs, no signal, no memory blow-up."""

from __future__ import annotations

import hashlib
import io
import json
import os
import pickle
import re
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest
import torch
from toy_tasks import toy_task

from torchrl_gofar.data import (
    DatasetCorruptedError,
    DatasetError,
    EpisodicDataset,
    load_gofar_pickle,
    load_minari,
    load_ogbench_npz,
)
from torchrl_gofar.data.dataset import _hash_files, _metadata_digest
from torchrl_gofar.envs import registry
from torchrl_gofar.envs.registry import register_task

OBS, GOAL, ACT, T = 4, 2, 3, 5
TESTS = str(Path(__file__).parent)


@pytest.fixture
def task():
    t = register_task(toy_task("_TestUntrustedToy", OBS, GOAL, ACT, T), overwrite=True)
    yield t
    registry._TASKS.pop(t.name, None)


def _dataset(task, e=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    return EpisodicDataset.from_episodes(
        torch.randn(e, T + 1, OBS, generator=g),
        torch.randn(e, T + 1, GOAL, generator=g),
        torch.randn(e, T, GOAL, generator=g),
        torch.rand(e, T, ACT, generator=g) * 2 - 1,
        task=task,
    )


def _run(script: str) -> subprocess.CompletedProcess:
    """``script`` in a fresh interpreter (tests/ on its path): a crash there is an exit code."""
    return subprocess.run(
        [sys.executable, "-c", f"import sys; sys.path.insert(0, {TESTS!r})\n" + script],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )


# --------------------------------------------------------------------------- dataset directories


class _Touch:
    """A pickle payload: unpickling it creates ``marker`` (as ``os.system`` could run anything)."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _rewrite_metadata(path: Path, edit) -> None:
    """Edit ``metadata.json`` and recompute its checksums, as anyone editing a dataset can."""
    meta = json.loads((path / "metadata.json").read_text())
    edit(meta)
    for rel in meta["tree_files"]:
        meta["tree_files"][rel] = hashlib.sha256((path / rel).read_bytes()).hexdigest()
    files = {k: (v["file"], v["dtype"], v["shape"]) for k, v in meta["tensors"].items()}
    meta["tensors"], meta["checksum"]["value"] = _hash_files(path, files)
    meta.pop("metadata_sha256")
    meta["metadata_sha256"] = _metadata_digest(meta)
    (path / "metadata.json").write_text(json.dumps(meta))


def test_a_dataset_directory_never_unpickles_and_refuses_what_it_does_not_declare(task, tmp_path):
    """A tensordict ``NonTensorData`` entry (its ``other.pickle`` creates a marker when
    unpickled) added to a dataset whose checksums were recomputed: the load refuses it by name
    and the marker never appears (was: tensordict's loader unpickled it, the load succeeded)."""
    ds = _dataset(task)
    path = ds.save(tmp_path / "ds")
    marker = tmp_path / "code-ran"
    layout = path / "data" / "meta.json"
    original = layout.read_text()
    entry = json.loads(original)
    entry["other"] = {"type": "NonTensorData"}
    layout.write_text(json.dumps(entry))
    (path / "data" / "other").mkdir()
    (path / "data" / "other" / "meta.json").write_text(
        json.dumps(
            {"_type": "<class 'tensordict.tensorclass.NonTensorData'>", "_is_non_tensor": True}
        )
    )
    payload = pickle.dumps(_Touch(marker))
    (path / "data" / "other" / "other.pickle").write_bytes(payload)
    _rewrite_metadata(path, lambda m: m["tree_files"].update({"data/other/meta.json": ""}))
    for verify in (True, False):
        with pytest.raises(DatasetCorruptedError, match=r"other/other.pickle is a pickle file"):
            EpisodicDataset.load(path, verify=verify)
    assert not marker.exists()
    # the same entry without its pickle: the layout file's NonTensorData entry is named
    (path / "data" / "other" / "other.pickle").unlink()
    with pytest.raises(
        DatasetCorruptedError, match=r"meta.json entry 'other' is a 'NonTensorData'"
    ):
        EpisodicDataset.load(path)
    (path / "data" / "other" / "meta.json").write_text(json.dumps({"_is_non_tensor": True}))
    layout.write_text(
        original.replace('"observation"', '"other":{"type":"TensorDict"},"observation"')
    )
    _rewrite_metadata(path, lambda m: None)
    with pytest.raises(DatasetCorruptedError, match=r"other/meta.json entry '_is_non_tensor'"):
        EpisodicDataset.load(path)
    assert not marker.exists()
    pickle.loads(payload)  # the payload was live: unpickling it is what creates the marker
    assert marker.exists()


def test_a_dataset_tree_holds_only_declared_files(task, tmp_path):
    path = _dataset(task).save(tmp_path / "ds")
    (path / "data" / "notes.txt").write_text("hello")
    with pytest.raises(
        DatasetCorruptedError, match=r"data/notes.txt is not a file of this dataset"
    ):
        EpisodicDataset.load(path)
    (path / "data" / "notes.txt").unlink()
    (path / "data" / "link.memmap").symlink_to(path / "data" / "observation.memmap")
    with pytest.raises(DatasetCorruptedError, match=r"data/link.memmap is a symbolic link"):
        EpisodicDataset.load(path)
    (path / "data" / "link.memmap").unlink()
    # a layout file that is no meta.json (e.g. to smuggle a pickle in as "declared")
    (path / "data" / "x.pkl").write_bytes(b"\x80\x04N.")
    _rewrite_metadata(path, lambda m: m["tree_files"].update({"data/x.pkl": ""}))
    with pytest.raises(DatasetCorruptedError, match=r"lists data/x.pkl as a layout file"):
        EpisodicDataset.load(path)


def test_checksums_detect_damage_but_not_a_recomputed_edit(task, tmp_path):
    """What docs/reliability.md says: the (unkeyed) checksums catch a changed byte, not an
    edit whose checksums were recomputed -- which is why loading never runs code either way."""
    ds = _dataset(task)
    path = ds.save(tmp_path / "ds")
    obs = path / "data" / "observation.memmap"
    data = bytearray(obs.read_bytes())
    data[0] ^= 0x01  # the lowest mantissa bit of the first value
    obs.write_bytes(bytes(data))
    with pytest.raises(DatasetCorruptedError, match=r"checksum mismatch in 'observation'"):
        EpisodicDataset.load(path)
    _rewrite_metadata(path, lambda m: None)  # tampering: recompute the checksums
    edited = EpisodicDataset.load(path)
    assert not torch.equal(edited.data["observation"], ds.data["observation"])


# --------------------------------------------------------------------------- GoFAR pickles

_PICKLE_BOMBS = r"""
import io, resource
import numpy as np
from torchrl_gofar.data import DatasetError, load_gofar_pickle
from toy_tasks import toy_task
from torchrl_gofar.envs.registry import register_task
task = register_task(toy_task("_BombToy", 4, 2, 3, 5), overwrite=True)
def g(module, name):  # STACK_GLOBAL of protocol 4
    return b"".join(b"\x8c" + bytes([len(s)]) + s.encode() for s in (module, name)) + b"\x93"
big = b"\x8a\x06" + (2**44).to_bytes(6, "little")  # LONG1 2**44
dims = b"J\x00\x00\x40\x00" * 2 + b"\x86"  # (2**22, 2**22)
bombs = {
    "deep": b"\x80\x04}" + b")" + b"\x85" * 200000 + b"Ns.",
    "bytearray": b"\x80\x04" + g("builtins", "bytearray") + big + b"\x85R.",
    "ndarray": b"\x80\x04" + g("numpy", "ndarray") + dims + b"\x85R.",
    "reconstruct": b"\x80\x04" + g("numpy._core.multiarray", "_reconstruct")
    + g("numpy", "ndarray") + dims + b"C\x01b\x87R.",
    # an object array whose list is shorter than its shape: segfaults numpy's __setstate__
    "object_array": __import__("pickle").dumps(np.array([1, 2, 3], dtype=object), protocol=4)
    .replace(b"K\x03\x85", b"J\x00\x00\x10\x00\x85"),
    "memo": b"\x80\x04Nr\xff\xff\xff\xff.",
}
for name, data in bombs.items():
    path = {root!r} + "/" + name + ".pkl"
    open(path, "wb").write(data)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    try:
        load_gofar_pickle(path, task)
        print(name, "LOADED")
    except DatasetError as err:
        grew = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) // 1024
        print(name, "REFUSED", grew, "MB", str(err).replace(chr(10), " | "))
"""


def test_crafted_pickles_are_one_line_errors_not_signals_or_allocations(tmp_path):
    """A 200 KB pickle of a tuple nested 200,000 deep as a dict key (was: segfault, exit 139),
    ``bytearray(2**44)``, ``numpy.ndarray((2**22, 2**22))``, an empty-array reconstruction of
    16 TiB (were: MemoryError), an object array whose data is shorter than its shape (a numpy
    segfault) and a memo index of 2**32 - 1: each a one-line DatasetError, memory unchanged."""
    out = _run(_PICKLE_BOMBS.replace("{root!r}", repr(str(tmp_path))))
    assert out.returncode == 0, (out.returncode, out.stderr[-3000:])  # -11 / 139: a segfault
    lines = {line.split()[0]: line for line in out.stdout.splitlines()}
    expected = {
        "deep": "nests containers deeper than 64 levels",
        "bytearray": r"bytearray\(int\)",
        "ndarray": r"numpy.ndarray\(\(4194304, 4194304\),\) is called directly",
        "reconstruct": "asks for 17592186044416 bytes",
        "object_array": r"shape \[1048576\] x object comes with other data",
        "memo": "memo entry 4294967295",
    }
    for name, message in expected.items():
        line = lines[name]
        assert " REFUSED " in line and f"{name}.pkl:" in line, line
        assert re.search(message, line), line
        assert "refused before allocating anything" in line, line
        assert int(line.split()[2]) < 32, line  # MB of peak memory added by the load


def test_the_restricted_unpickler_still_reads_every_protocol(task, tmp_path):
    rng = np.random.default_rng(0)
    buf = {
        "o": rng.normal(size=(2, T + 1, OBS)),
        "ag": rng.normal(size=(2, T + 1, GOAL)).astype(">f8"),  # another byte order
        "g": rng.normal(size=(2, T, GOAL)),
        "u": rng.uniform(-1, 1, size=(2, T, ACT)).astype(np.float32),
        "names": np.array(["a", "bc"]),
        "objects": np.array([1, "x", None], dtype=object),
        "nested": {(1, (2, (3,))): [np.int64(4), bytearray(b"ab"), frozenset({1})]},
    }
    for protocol in range(pickle.HIGHEST_PROTOCOL + 1):
        (tmp_path / "b.pkl").write_bytes(pickle.dumps(buf, protocol=protocol))
        ds = load_gofar_pickle(tmp_path / "b.pkl", task)
        assert torch.equal(
            ds.data["observation"],
            torch.as_tensor(buf["o"][:, :-1], dtype=torch.float32).reshape(-1, OBS),
        )
        assert torch.equal(
            ds.data["next", "achieved_goal"],
            torch.as_tensor(buf["ag"][:, 1:].astype("<f8"), dtype=torch.float32).reshape(-1, GOAL),
        )
        assert ds.metadata["source"]["ignored_keys"] == ["names", "nested", "objects"]


# --------------------------------------------------------------------------- OGBench npz


def _zip(path: Path, members: list[tuple[str, int, bytes, int, int]]) -> None:
    """A zip file of ``(name, method, payload, uncompressed size, crc32)`` members, by hand
    (to store a deflate stream made without inflating it first)."""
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


def _npy(array: np.ndarray) -> tuple[bytes, int, int]:
    buf = io.BytesIO()
    np.save(buf, array)
    data = buf.getvalue()
    return data, len(data), zlib.crc32(data)


def _ogbench_arrays(m=8):
    rng = np.random.default_rng(0)
    terminals = np.zeros(m, np.float32)
    terminals[[3, m - 1]] = 1
    return {
        "observations": rng.normal(size=(m, 4)).astype(np.float32),
        "actions": rng.uniform(-1, 1, size=(m, 2)).astype(np.float32),
        "terminals": terminals,
    }


@pytest.fixture
def state_task():
    t = register_task(toy_task("_TestUntrustedState", 4, 4, 2, 5), overwrite=True)
    yield t
    registry._TASKS.pop(t.name, None)


_NPZ_BOMB = r"""
import resource
from torchrl_gofar.data import DatasetError, load_ogbench_npz
from toy_tasks import toy_task
from torchrl_gofar.envs.registry import register_task
task = register_task(toy_task("_NpzBombToy", 4, 4, 2, 5), overwrite=True)
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
try:
    load_ogbench_npz({path!r}, task)
    print("LOADED")
except DatasetError as err:
    print("REFUSED", str(err).replace(chr(10), " | "))
print("GREW", (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) // 1024)
"""


def test_a_deflate_bomb_in_a_raw_npz_member_is_refused_in_little_memory(tmp_path):
    """A 1.3 MB npz whose raw member ``observations`` (no ``.npy``: np.load reads it whole, in
    place of ``observations.npy``) inflates to 1.25 GiB: refused from the zip's declared size
    against the budget (100x the file + 64 MiB, ~195 MB here), peak memory unchanged (was: 2.2
    GiB read before any error)."""
    mib = 1 << 20
    deflate = zlib.compressobj(9, zlib.DEFLATED, -15)
    block = deflate.compress(bytes(mib)) + deflate.flush(zlib.Z_FULL_FLUSH)
    blocks = 1280
    crc = 0
    for _ in range(blocks):
        crc = zlib.crc32(bytes(mib), crc)
    bomb = ("observations", 8, block * blocks + deflate.flush(), blocks * mib, crc)  # 8: deflate
    arrays = _ogbench_arrays()
    members = [bomb] + [(f"{k}.npy", 0, *_npy(v)) for k, v in arrays.items()]
    path = tmp_path / "bomb.npz"
    _zip(path, members)
    assert 1.2e6 < path.stat().st_size < 1.5e6
    out = _run(_NPZ_BOMB.format(path=str(path)))
    assert out.returncode == 0, out.stderr[-3000:]
    assert f"REFUSED {path}: observations inflates to {blocks * mib} bytes" in out.stdout, (
        out.stdout
    )
    assert "refused before reading it" in out.stdout
    assert int(out.stdout.split("GREW")[1]) < 64, out.stdout  # MB; the bomb is 1280 MB


def test_npz_members_are_checked_whatever_their_names_and_dtypes(state_task, tmp_path):
    arrays = _ogbench_arrays()
    path = tmp_path / "x.npz"
    # a raw-named member with a .npy header declaring 40 TiB (was: np.load's MemoryError)
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        header, {"descr": "<f4", "fortran_order": False, "shape": (10**13, 4)}
    )
    fake = header.getvalue() + bytes(64)
    _zip(
        path,
        [("observations", 0, fake, len(fake), zlib.crc32(fake))]
        + [(f"{k}.npy", 0, *_npy(v)) for k, v in arrays.items()],
    )
    with pytest.raises(DatasetError, match=r"x.npz: observations declares 160000000000000 bytes"):
        load_ogbench_npz(path, state_task)
    # two members np.load reads under one key
    _zip(
        path,
        [(f"{k}.npy", 0, *_npy(v)) for k, v in arrays.items()]
        + [("observations", 0, b"ab", 2, zlib.crc32(b"ab"))],
    )
    with pytest.raises(DatasetError, match=r"observations.npy and observations are both read"):
        load_ogbench_npz(path, state_task)
    # strings (astype would parse them as numbers) and objects are refused by key
    for bad, kind in (
        (arrays["observations"].astype(str), "unicode strings"),
        (arrays["observations"].astype(object), "Python objects"),
    ):
        np.savez(path, **{**arrays, "observations": bad})
        with pytest.raises(DatasetError, match=rf"'observations' is an array of .*\({kind}\)"):
            load_ogbench_npz(path, state_task)
    np.savez(path, **{**arrays, "actions": arrays["actions"].astype("S8")})
    with pytest.raises(DatasetError, match=r"'actions' is an array of \|S8 \(byte strings\)"):
        load_ogbench_npz(path, state_task)
    np.savez(path, **arrays)  # the valid file loads as before
    assert load_ogbench_npz(path, state_task).episode_length.tolist() == [3, 3]


# --------------------------------------------------------------------------- Minari HDF5


def _write_minari(path: Path, n: int = 3) -> np.ndarray:
    h5py = pytest.importorskip("h5py")
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(n, ACT))
    with h5py.File(path, "w") as f:
        ep = f.create_group("episode_0")
        obs = ep.create_group("observations")
        obs.create_dataset("observation", data=rng.normal(size=(n + 1, OBS)))
        obs.create_dataset("achieved_goal", data=rng.normal(size=(n + 1, GOAL)))
        obs.create_dataset("desired_goal", data=np.zeros((n + 1, GOAL)))
        ep.create_dataset("actions", data=actions)
        ep.create_dataset("rewards", data=np.zeros(n))
        ep.create_dataset("terminations", data=np.zeros(n, bool))
        ep.create_dataset("truncations", data=np.eye(n, dtype=bool)[-1])
    return actions


def test_a_damaged_minari_file_is_one_line_naming_it(task, tmp_path):
    path = tmp_path / "main_data.hdf5"
    _write_minari(path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])  # truncated (was: h5py's OSError traceback)
    with pytest.raises(DatasetError, match=rf"{path} is not a readable HDF5 file"):
        load_minari(path, task, reader="h5py")
    path.write_bytes(data[:96] + bytes(len(data) - 96))  # everything after the superblock zeroed
    with pytest.raises(DatasetError, match=rf"{path} is not a readable HDF5 file"):
        load_minari(path, task, reader="h5py")


def test_minari_external_links_behind_soft_links_are_refused(task, tmp_path):
    """``actions`` a soft link to an external link into another file (was: loaded that file's
    array silently); a soft link within the file still loads."""
    import h5py

    other = tmp_path / "other.hdf5"
    with h5py.File(other, "w") as f:
        f.create_dataset("actions", data=np.full((3, ACT), 0.5))
        f.create_group("grp").create_dataset("actions", data=np.full((3, ACT), 0.5))
    cases = {
        "soft_to_external": ("/ext", {"ext": h5py.ExternalLink(str(other), "/actions")}),
        "through_external_group": (
            "/extgrp/actions",
            {"extgrp": h5py.ExternalLink(str(other), "/grp")},
        ),
        "soft_chain": (
            "/a",
            {"a": h5py.SoftLink("/b"), "b": h5py.ExternalLink(str(other), "/actions")},
        ),
    }
    for name, (target, extra) in cases.items():
        path = tmp_path / f"{name}.hdf5"
        _write_minari(path)
        with h5py.File(path, "a") as f:
            for key, link in extra.items():
                f[key] = link
            del f["episode_0/actions"]
            f["episode_0/actions"] = h5py.SoftLink(target)
        with pytest.raises(
            DatasetError, match=r"episode_0/actions is a soft link to .*external link"
        ):
            load_minari(path, task, reader="h5py")
    path = tmp_path / "internal.hdf5"
    actions = _write_minari(path)
    with h5py.File(path, "a") as f:
        f.move("episode_0/actions", "kept_actions")
        f["episode_0/actions"] = h5py.SoftLink("/kept_actions")
    ds = load_minari(path, task, reader="h5py")
    assert torch.equal(ds.data["action"], torch.as_tensor(actions, dtype=torch.float32))
