"""The manifest of shipped results: an unmodified checkout verifies clean, a flipped byte is
named, a shipped entry that fails is an error that moves nothing, and writes keep it current."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from gearshift_env.infra.files import Store, digest_file, write_text
from gearshift_env.infra.manifest import (
    MANIFEST,
    AlteredShippedFile,
    check,
    governing,
    rewrite,
    start,
    verify,
)

RESULTS = Path(__file__).resolve().parents[2] / "results"


def test_the_checkout_verifies_clean():
    assert verify(RESULTS) == []


def _shipped(tmp_path: Path) -> Path:
    root = tmp_path / "results"
    (root / "jstar").mkdir(parents=True)
    start(root)
    return root


def test_a_flipped_byte_is_named_and_a_missing_or_unlisted_file_too(tmp_path):
    root = tmp_path / "results"
    shutil.copytree(RESULTS / "evaluate", root / "evaluate")
    start(root).write_text(
        "".join(line + "\n" for line in (RESULTS / MANIFEST).read_text().splitlines()
                if line.split("  ", 1)[1].startswith("evaluate/"))
    )  # fmt: skip
    assert verify(root) == []
    victim = root / "evaluate" / "heuristic" / "summary.json"
    data = bytearray(victim.read_bytes())
    data[10] ^= 1
    victim.write_bytes(bytes(data))
    (root / "evaluate" / "random" / "results.csv").unlink()
    (root / "evaluate" / "stray.txt").write_text("x")
    found = {(p.kind, p.path.relative_to(root).as_posix()) for p in verify(root)}
    assert found == {
        ("altered", "evaluate/heuristic/summary.json"),
        ("missing", "evaluate/random/results.csv"),
        ("unlisted", "evaluate/stray.txt"),
    }
    with pytest.raises(AlteredShippedFile, match="summary.json.*git checkout"):
        check(victim)
    assert rewrite(root / "evaluate") and verify(root) == []  # recorded on purpose


def test_store_writes_and_removals_are_recorded(tmp_path):
    root = _shipped(tmp_path)
    store = Store(root / "jstar")
    assert store.shipped
    store.put("a.npz", lambda p: p.write_bytes(b"abc"), key="k")
    assert verify(root) == []
    lines = (root / MANIFEST).read_text()
    assert f"{digest_file(root / 'jstar' / 'a.npz')}  jstar/a.npz" in lines
    store.remove("a.npz")
    assert verify(root) == [] and "a.npz" not in (root / MANIFEST).read_text()


@pytest.mark.parametrize("how", ["flipped", "sidecar recomputed"])
def test_a_damaged_shipped_entry_is_an_error_and_stays(tmp_path, how):
    root = _shipped(tmp_path)
    store = Store(root / "jstar")
    store.put("a.npz", lambda p: p.write_bytes(b"abc"), key="k")
    entry = root / "jstar" / "a.npz"
    entry.write_bytes(b"abd")  # behind the tools' back
    if (
        how == "sidecar recomputed"
    ):  # someone who makes the sidecar match: the manifest still differs
        side = entry.with_name("a.npz.sha256.json")
        record = json.loads(side.read_text())
        record["sha256"] = digest_file(entry)
        side.write_text(json.dumps(record))
    with pytest.raises(AlteredShippedFile, match="a.npz"):
        store.load("a.npz", Path.read_bytes, key="k")
    assert entry.read_bytes() == b"abd" and not list(root.rglob("*.corrupt-*"))


def test_gearshift_verify_names_a_flipped_byte(tmp_path, capsys):
    from gearshift_cli.main import main

    assert main(["verify"]) == 0  # the checkout's results/
    root = tmp_path / "results"
    shutil.copytree(RESULTS / "heuristic", root / "heuristic")
    start(root).write_text(
        "".join(line + "\n" for line in (RESULTS / MANIFEST).read_text().splitlines()
                if line.split("  ", 1)[1].startswith("heuristic/"))
    )  # fmt: skip
    victim = root / "heuristic" / "heuristic-tuned.json"
    victim.write_bytes(victim.read_bytes().replace(b"0", b"1", 1))
    capsys.readouterr()
    assert main(["verify", str(root)]) == 1
    assert f"altered: {victim}" in capsys.readouterr().out
    from baselines.tune import load_gains

    with pytest.raises(AlteredShippedFile, match="heuristic-tuned.json"):
        load_gains(victim)  # a read checks it too


def test_a_foreign_sha256sums_governs_nothing_and_is_never_written(tmp_path, capsys):
    """A SHA256SUMS the project did not put (no marker beside it: a download's in a home
    folder) is not a manifest: the files below it are not shipped, a write through the
    store leaves it as it was, and ``verify --record`` there plants nothing."""
    from gearshift_cli.main import main

    foreign = tmp_path / MANIFEST
    foreign.write_text(f"{'0' * 64} *some-download.iso\n")  # sha256sum -b's format
    before = foreign.read_bytes()
    store = Store(tmp_path / "cache" / "jstar")
    assert not store.shipped and governing(tmp_path / "cache" / "x") is None
    store.put("a.npz", lambda p: p.write_bytes(b"abc"), key="k")
    assert foreign.read_bytes() == before
    assert main(["verify", "--record", str(tmp_path / "cache")]) == 2
    assert "no gearshift manifest" in capsys.readouterr().err
    assert not (tmp_path / "cache" / MANIFEST).exists() and foreign.read_bytes() == before


def test_binary_mode_lines_are_read_in_the_projects_manifest(tmp_path):
    root = _shipped(tmp_path)
    write_text(root / "jstar" / "a.txt", "x")
    (root / MANIFEST).write_text(f"{digest_file(root / 'jstar' / 'a.txt')} *jstar/a.txt\n")
    assert verify(root) == [] and check(root / "jstar" / "a.txt")
