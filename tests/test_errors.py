"""Every bad input: exit code 2, one line on stderr naming the file and the problem, no traceback,
and nothing already written is lost."""

from __future__ import annotations

import io
import os
import uuid
import zipfile

import pytest
from conftest import run_tdrp
from mcap.writer import Writer

from tdrp_cli.data.schema import METADATA_NAME, DatasetMeta


def foreign_mcap(path, metadata=None, schema_name="foxglove.Log"):
    with open(path, "wb") as stream:
        writer = Writer(stream)
        writer.start()
        if metadata:
            writer.add_metadata(METADATA_NAME, metadata)
        schema = writer.register_schema(schema_name, "protobuf", b"")
        channel = writer.register_channel("/tdrp/step", "protobuf", schema)
        writer.add_message(channel, 0, b"", 0)
        writer.finish()
    return path


def good_meta(**changes) -> dict[str, str]:
    meta = DatasetMeta("maze:medium", 8, 2, ["o"] * 8, ["a"] * 2, 0.01, "random", 0, uuid.uuid4().hex).to_record()
    return {**meta, **changes}


def bad_files(tmp_path, tiny_dataset):
    (tmp_path / "empty.mcap").write_bytes(b"")
    (tmp_path / "random.mcap").write_bytes(bytes(range(256)) * 20)
    raw = tiny_dataset.read_bytes()
    (tmp_path / "truncated.mcap").write_bytes(raw[: len(raw) // 2])
    foreign_mcap(tmp_path / "foreign.mcap")
    foreign_mcap(tmp_path / "schema.mcap", metadata=good_meta())
    foreign_mcap(tmp_path / "version.mcap", metadata=good_meta(format_version="99"), schema_name="tdrp.Step")
    (tmp_path / "nodir").mkdir()
    return {
        "missing.mcap": "no such file",
        "empty.mcap": "empty file",
        "random.mcap": "not an MCAP file",
        "truncated.mcap": "truncated; run tdrp recover",
        "foreign.mcap": "not a tdrp dataset",
        "schema.mcap": "not a tdrp dataset",
        "version.mcap": "format version 99",
        "nodir": "holds no .mcap shards",
        "*.nomatch": "matches no file",
    }


def test_bad_datasets_give_one_line_and_exit_2(tmp_path, tiny_dataset):
    for name, problem in bad_files(tmp_path, tiny_dataset).items():
        result = run_tdrp("info", tmp_path / name)
        assert result.code == 2, (name, result.stderr)
        line = result.error_line()
        assert problem in line and name in line, (name, line)


def test_debug_variable_shows_the_traceback(tmp_path):
    result = run_tdrp("info", tmp_path / "missing.mcap", env={"TDRP_DEBUG": "1"})
    assert result.code != 0 and "Traceback" in result.stderr


@pytest.mark.parametrize(
    "args,problem",
    [
        (["collect", "bogus:x", "-o", "x.mcap"], "unknown env family"),
        (["collect", "maze:medium?start=sideways", "-o", "x.mcap"], "start='sideways'"),
        (["collect", "maze:medium?colour=red", "-o", "x.mcap"], "unknown maze option"),
        (["collect", "maze:nowhere", "-o", "x.mcap"], "unknown maze 'nowhere'"),
        (["collect", "gym:Nope-v0", "-o", "x.mcap"], "Nope"),
        (["collect", "maze:medium", "--episodes", "x", "-o", "x.mcap"], "--episodes"),
        (["collect", "maze:medium", "--episodes", "0", "-o", "x.mcap"], "--episodes must be >= 1"),
        (["collect", "maze:medium", "--bogus", "-o", "x.mcap"], "--bogus"),
        (["collect", "maze:medium"], "--output"),
        (["collect", "maze:medium", "--policy", "nope", "-o", "x.mcap"], "unknown policy"),
        (["collect", "maze:medium", "--policy", "missing.zip", "-o", "x.mcap"], "missing.zip: no such policy file"),
        (["collect", "gym:CartPole-v1", "--policy", "expert", "-o", "x.mcap"], "no scripted expert"),
        (["collect", "maze:medium", "-o", "nodir/x.mcap"], "no such directory"),
    ],
)
def test_bad_commands_give_one_line_and_exit_2(tmp_path, args, problem):
    result = run_tdrp(*[str(tmp_path / a) if a.endswith((".mcap", ".zip")) else a for a in args])
    assert result.code == 2, result.stderr
    assert problem in result.error_line()
    assert not list(tmp_path.glob("*.mcap*"))  # nothing written


def test_bad_policy_zip(tmp_path):
    (tmp_path / "bad.zip").write_bytes(b"not a zip")
    result = run_tdrp("collect", "maze:umaze", "--policy", tmp_path / "bad.zip", "-o", tmp_path / "x.mcap")
    assert result.code == 2 and "bad.zip: not a stable-baselines3 zip" in result.error_line()


class _RunsCode:
    """A pickle that, if ever unpickled, creates the marker file: no tdrp load may run it."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_files_that_would_run_code_are_refused_in_one_line(tmp_path):
    import torch
    from stable_baselines3 import PPO

    marker = tmp_path / "ran"
    evil = tmp_path / "evil.pt"
    torch.save({"format": "tdrp.encoder", "payload": _RunsCode(marker)}, evil)
    for command in (["eval-encoder", evil, tmp_path / "none.mcap"], ["shape", evil, evil, "-o", tmp_path / "r.pt"]):
        result = run_tdrp(*command)
        assert result.code == 2 and len(result.stderr.strip().splitlines()) == 1, result.stderr
        assert "evil.pt: not a tdrp encoder file (it holds a pickled posix.system" in result.error_line()
    policy = tmp_path / "policy.zip"
    PPO("MlpPolicy", "Pendulum-v1", n_steps=64, batch_size=64, device="cpu").save(policy)
    swapped = tmp_path / "swapped.zip"
    with zipfile.ZipFile(policy) as source, zipfile.ZipFile(swapped, "w") as target:
        for item in source.namelist():
            data = source.read(item)
            if item == "policy.pth":
                buffer = io.BytesIO()
                torch.save({"weights": _RunsCode(marker)}, buffer)
                data = buffer.getvalue()
            target.writestr(item, data)
    result = run_tdrp("collect", "gym:Pendulum-v1", "--policy", swapped, "-o", tmp_path / "x.mcap")
    assert result.code == 2 and len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert "swapped.zip: cannot load as a PPO policy (it holds a pickled posix.system" in result.error_line()
    assert not marker.exists() and not (tmp_path / "x.mcap").exists()


def test_existing_output_is_never_overwritten_without_force(tmp_path, tiny_dataset):
    before = tiny_dataset.read_bytes()
    result = run_tdrp("collect", "maze:umaze", "--episodes", "1", "-o", tiny_dataset)
    assert result.code == 2 and "already exists; pass --force" in result.error_line()
    assert tiny_dataset.read_bytes() == before
    result = run_tdrp("recover", tiny_dataset, "-o", tiny_dataset)
    assert result.code == 2 and "must differ from the input" in result.error_line()
    assert tiny_dataset.read_bytes() == before
    target = tmp_path / "taken.mcap"
    target.write_bytes(b"keep me")
    result = run_tdrp("recover", tiny_dataset, "-o", target)
    assert result.code == 2 and "already exists" in result.error_line() and target.read_bytes() == b"keep me"


def test_recover_errors(tmp_path):
    for name, content, problem in [
        ("none.mcap", None, "no such file"),
        ("empty.mcap", b"", "empty file"),
        ("random.mcap", bytes(range(256)), "not an MCAP file"),
    ]:
        if content is not None:
            (tmp_path / name).write_bytes(content)
        result = run_tdrp("recover", tmp_path / name, "-o", tmp_path / "out.mcap")
        assert result.code == 2 and problem in result.error_line() and name in result.error_line()
    foreign_mcap(tmp_path / "foreign.mcap")
    result = run_tdrp("recover", tmp_path / "foreign.mcap", "-o", tmp_path / "out.mcap")
    assert result.code == 2 and "not a tdrp dataset" in result.error_line()
    assert not (tmp_path / "out.mcap").exists()


def test_unwritable_output_is_one_line(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    result = run_tdrp("collect", "maze:umaze", "--episodes", "1", "-o", blocker / "x.mcap")
    assert result.code == 2 and "file: not a directory" in result.error_line()


def test_a_dataset_without_episodes_is_refused_by_name(tmp_path):
    """A shard closed before its first episode: `info` shows it, the commands that learn from data
    say it holds none (not a rank error from deep inside a fit)."""
    from tdrp_cli.data.writer import TrajectoryWriter

    empty = tmp_path / "empty.mcap"
    TrajectoryWriter(empty, DatasetMeta.from_record(good_meta())).close()
    assert run_tdrp("info", empty).code == 0
    result = run_tdrp("fit-encoder", empty, "-o", tmp_path / "e.pt")
    assert result.code == 2, result.stderr
    assert result.error_line() == f"tdrp: error: {empty}: holds no complete episode (`tdrp info` shows what it holds)"
    assert not (tmp_path / "e.pt").exists()
