"""Damaged recordings and failing writes: recover keeps every intact episode and counts the rest;
the reader never crashes or hangs on a damaged file; a write that fails part-way leaves the
previous output and the inputs as they were, and no temporary file."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import run_tdrp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from tdrp_cli.data.reader import load_dataset
from tdrp_cli.data.recover import recover
from tdrp_cli.errors import TdrpError


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """Ten expert episodes on umaze, one chunk each, and each episode's arrays by number."""
    out = tmp_path_factory.mktemp("faults") / "orig.mcap"
    result = run_tdrp("collect", "maze:umaze?start=random", "--policy", "expert", "--episodes", "10", "-o", out)
    assert result.code == 0, result.stderr
    return out, episodes_of(load_dataset(out))


def episodes_of(data) -> dict[int, bytes]:
    """Episode number -> a digest of every array of that episode."""
    out = {}
    for e, number in enumerate(data.episode_ids.tolist()):
        rows = data.episode_slice(e)
        parts = [data.obs[rows], data.actions[rows], data.rewards[rows], data.success[rows], data.final_obs[e]]
        out[number] = hashlib.sha256(b"".join(np.ascontiguousarray(p).tobytes() for p in parts)).digest()
    return out


def chunk_spans(path) -> list[tuple[int, int]]:
    with open(path, "rb") as stream:
        summary = make_reader(stream).get_summary()
    return sorted((c.chunk_start_offset, c.chunk_length) for c in summary.chunk_indexes)


def damaged_copy(source, target, offsets, flip: int = 0xFF) -> None:
    data = bytearray(source.read_bytes())
    for offset in offsets:
        data[offset] ^= flip
    target.write_bytes(bytes(data))


def offsets_to_damage(path) -> list[tuple[str, int]]:
    """A byte at every chunk's start (its opcode), length field, middle and end, and in the summary."""
    spans = chunk_spans(path)
    size = path.stat().st_size
    places = []
    for k, (start, length) in enumerate(spans):
        places += [(f"chunk{k}-opcode", start), (f"chunk{k}-length", start + 3)]
        places += [(f"chunk{k}-middle", start + length // 2), (f"chunk{k}-end", start + length - 1)]
    last_end = spans[-1][0] + spans[-1][1]
    places += [("summary", (last_end + size) // 2), ("footer", size - 12)]
    return places


def test_recover_keeps_every_intact_episode_after_damage_anywhere(recording, tmp_path):
    original, episodes = recording
    for place, offset in offsets_to_damage(original):
        broken, fixed = tmp_path / f"{place}.mcap", tmp_path / f"{place}-fixed.mcap"
        damaged_copy(original, broken, [offset])
        before = broken.read_bytes()
        report = recover(broken, fixed)
        assert broken.read_bytes() == before  # the input is only read
        kept = episodes_of(load_dataset(fixed))
        assert all(episodes[n] == digest for n, digest in kept.items()), place  # bit for bit
        assert report.kept_episodes == len(kept), place
        assert len(kept) >= len(episodes) - 1, (place, sorted(kept))  # one chunk holds one episode
        if not place.startswith(("summary", "footer")):  # everything the summary repeats is in the data
            assert report.kept_episodes + report.lost_episodes == len(episodes), (place, report)


def test_recover_counts_a_damaged_chunk_in_the_middle(recording, tmp_path):
    original, episodes = recording
    start, length = chunk_spans(original)[4]
    broken = tmp_path / "b.mcap"
    damaged_copy(original, broken, [start + length // 2])
    result = run_tdrp("recover", broken, "-o", tmp_path / "f.mcap", "--json")
    assert result.code == 0, result.stderr
    report = result.json()
    assert report["kept_episodes"] == len(episodes) - 1 and report["missing_episodes"] == 1
    assert report["damaged_regions"] == 1 and report["unreadable_bytes"] >= length
    assert not report["was_complete"]
    assert sorted(episodes_of(load_dataset(tmp_path / "f.mcap"))) == sorted(set(episodes) - {4})


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    flips=st.lists(st.tuples(st.floats(0, 1, exclude_max=True), st.integers(1, 255)), max_size=6),
    keep=st.floats(0.05, 1.0),
    swap=st.booleans(),
)
def test_reader_and_recover_survive_random_damage(recording, tmp_path, flips, keep, swap):
    """Random byte flips, a truncation and two chunks swapped: a one-line refusal, or episodes
    that are a subset of the original's, bit for bit; never a crash, never a hang."""
    original, episodes = recording
    data = bytearray(original.read_bytes())
    if swap:
        (a, la), (b, lb) = chunk_spans(original)[2:4]
        assert a + la == b or a + la < b
        data[a : b + lb] = data[b : b + lb] + data[a + la : b] + data[a : a + la]
    for where, mask in flips:
        data[int(where * len(data))] ^= mask
    data = data[: max(1, int(len(data) * keep))]
    broken = tmp_path / "random.mcap"
    broken.write_bytes(bytes(data))
    for read in (lambda: load_dataset(broken), lambda: load_dataset(recover(broken, tmp_path / "r.mcap", True).output)):
        try:
            found = episodes_of(read())
        except TdrpError as exc:
            assert "\n" not in str(exc) and (broken.name in str(exc) or "r.mcap" in str(exc)), exc
            continue
        assert all(episodes.get(n) == digest for n, digest in found.items())


@pytest.fixture(scope="module")
def models(recording, tmp_path_factory):
    """A small encoder and goal set of the recording, made by the real commands."""
    original, _ = recording
    out = tmp_path_factory.mktemp("fault-models")
    fit = ["fit-encoder", original, "-o", out / "enc.pt", "--method", "tdrp", "--epochs", "1", "--hidden", "16"]
    assert run_tdrp(*fit).code == 0
    assert run_tdrp("goals", out / "enc.pt", original, "-o", out / "goals.pt").code == 0
    return out


WRITERS = {
    "fit-encoder": lambda data, models, out: ["fit-encoder", data, "-o", out, "--epochs", "1", "--hidden", "16"],
    "goals": lambda data, models, out: ["goals", models / "enc.pt", data, "-o", out],
    "shape": lambda data, models, out: ["shape", models / "enc.pt", models / "goals.pt", "-o", out],
    "collect": lambda data, models, out: ["collect", "maze:umaze", "--episodes", "3", "-o", out],
    "recover": lambda data, models, out: ["recover", data, "-o", out],
}
# (command, file size limit): each below the command's output size; collect's above the env's own
# temporary model file (PointMaze writes one), so the limit hits the recording
FAILING_WRITES = [
    ("fit-encoder", 1),
    ("fit-encoder", 2048),
    ("goals", 1),
    ("goals", 1024),
    ("shape", 1),
    ("shape", 2048),
    ("recover", 1),
    ("recover", 4096),
    ("recover", 20_000),
    ("collect", 8_000),
    ("collect", 30_000),
]


def limited(limit: int, *args) -> subprocess.CompletedProcess:
    """`tdrp ARGS` with files limited to `limit` bytes (RLIMIT_FSIZE; SIGXFSZ ignored, so a write
    past it fails with EFBIG as on a full disk)."""
    code = (
        "import resource, signal, sys; signal.signal(signal.SIGXFSZ, signal.SIG_IGN); "
        f"resource.setrlimit(resource.RLIMIT_FSIZE, ({limit}, resource.RLIM_INFINITY)); "
        "from tdrp_cli.cli.app import main; sys.argv = ['tdrp', *sys.argv[1:]]; main()"
    )
    return subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize(("command", "limit"), FAILING_WRITES)
def test_a_write_failing_part_way_leaves_everything_as_it_was(recording, models, tmp_path, command, limit):
    """A file size limit makes the writer fail at `limit` bytes: exit 2 naming the file, the
    previous output intact, the input intact, no temporary file (collect: an `.active` file only
    if it holds finished episodes, and the error says how to recover them)."""
    original, _ = recording
    data = tmp_path / "in.mcap"
    data.write_bytes(original.read_bytes())
    out = tmp_path / "out.file"
    out.write_bytes(b"the previous output")
    proc = limited(limit, *WRITERS[command](data, models, out), "--force")
    assert proc.returncode == 2, proc.stderr
    line = proc.stderr.strip().splitlines()[-1]
    assert line.startswith("tdrp: error: ") and "out.file" in line and "cannot write it" in line, proc.stderr
    assert "Traceback" not in proc.stderr
    assert out.read_bytes() == b"the previous output" and data.read_bytes() == original.read_bytes()
    left = sorted(p.name for p in tmp_path.iterdir())
    if "tdrp recover" in line:  # collect keeps its finished episodes in the .active file, and says so
        assert command == "collect" and left == ["in.mcap", "out.file", "out.file.active"]
        assert run_tdrp("recover", tmp_path / "out.file.active", "-o", tmp_path / "saved.mcap").code == 0
        assert load_dataset(tmp_path / "saved.mcap").num_episodes >= 1
    else:
        assert left == ["in.mcap", "out.file"]


def test_train_whose_write_fails_says_which_file_and_leaves_no_temporary(tmp_path):
    run = tmp_path / "run"
    proc = limited(20_000, "train", "maze:umaze", "-o", run, "--timesteps", "512", "--num-envs", "2", "--n-steps", "64")
    assert proc.returncode == 2, proc.stderr
    line = proc.stderr.strip().splitlines()[-1]
    assert line.startswith(f"tdrp: error: {run}/") and "cannot write it" in line, proc.stderr
    assert "Traceback" not in proc.stderr and not [p for p in run.rglob("*") if ".tmp" in p.name]


def test_a_directory_as_output_is_refused_before_any_work(recording, tmp_path):
    """`-o some_dir --force`: exit 2 at once, the directory untouched, no temporary file."""
    original, _ = recording
    target = tmp_path / "target"
    target.mkdir()
    (target / "keep").write_text("x")
    for command in (
        ["fit-encoder", original, "-o", target, "--epochs", "1"],
        ["recover", original, "-o", target],
    ):
        result = run_tdrp(*command, "--force")
        assert result.code == 2 and result.error_line() == f"tdrp: error: {target}: is a directory; give a file name"
        assert sorted(p.name for p in tmp_path.iterdir()) == ["target"] and (target / "keep").read_text() == "x"


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only directories")
def test_an_unwritable_directory_is_refused_before_any_work(recording, tmp_path):
    original, _ = recording
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        result = run_tdrp("fit-encoder", original, "-o", locked / "enc.pt")
        assert result.code == 2 and "not writable" in result.error_line()
    finally:
        locked.chmod(0o700)
