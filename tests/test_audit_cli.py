"""`terrainforge audit` from the command line: the exact line after `annotate`, one-line errors."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cli import terrainforge_app
from terrainforge.dataset import write_dataset
from test_audit_render import example_records

REPO = Path(__file__).resolve().parent.parent


def test_missing_dataset_and_missing_audit_are_one_line_errors(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    runner = CliRunner()
    result = runner.invoke(terrainforge_app, ["audit", "--sample", "200"])
    assert result.exit_code == 2
    assert "data.parquet: not found; annotate a corpus first" in result.output
    assert len(result.output.strip().splitlines()) == 1
    result = runner.invoke(terrainforge_app, ["audit", "report"])
    assert result.exit_code == 2 and "no audit here" in result.output
    write_dataset(example_records()[:1], tmp_path / "data.parquet", {}, "robot")  # stairs only
    result = runner.invoke(terrainforge_app, ["audit", "--category", "chair", "--no-serve"])
    assert result.exit_code == 2 and "no clips of the categories chair (it has stairs)" in result.output


def _port_free(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) != 0


@pytest.mark.slow
def test_the_exact_line_after_annotate_starts_a_working_audit(tmp_path):
    """`terrainforge audit --sample 200` in the folder where `annotate --out data.parquet` wrote."""
    if not _port_free(8765):
        pytest.skip("port 8765 (the default) is taken on this machine")
    write_dataset(example_records(), tmp_path / "data.parquet", {}, "robot")
    exe = Path(sys.executable).with_name("terrainforge")
    process = subprocess.Popen([str(exe), "audit", "--sample", "200"], cwd=tmp_path, stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True, env=dict(os.environ, COLUMNS="200"))
    lines = []
    try:
        deadline = time.time() + 300
        while time.time() < deadline:
            line = process.stdout.readline()
            lines.append(line)
            if "audit page:" in line or not line:
                break
        assert "audit page: http://127.0.0.1:8765/" in lines[-1], "".join(lines)
        state = json.loads(urllib.request.urlopen("http://127.0.0.1:8765/api/state", timeout=10).read())
        assert state["total"] == 3 and all(c["preview"] and "keyframes" in c["preview"] for c in state["clips"])
    finally:
        process.send_signal(signal.SIGINT)
        out, _ = process.communicate(timeout=30)
    assert process.returncode == 0, out
    assert "stopped: 0 of 3 judged" in out
    assert (tmp_path / "audit" / "sample.json").exists()
