"""--backend ray: the same rows as the local backend, a killed Ray worker loses and duplicates no episode, and a
missing Ray is one clear line. The Ray tests start their own Ray (a local one, or a head on loopback) and stop it."""

from __future__ import annotations

import csv
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from monoavoid.cli import main
from monoavoid.system.evaluation import EvaluateConfig, evaluate
from monoavoid.system.systems import SystemConfig

STRAIGHT = SystemConfig(system="straight", depth="true")  # fast episodes, every outcome kind, no weights
COLUMNS = ("seed", "outcome", "steps", "nominal_steps", "final_x_m", "collision_with", "total_reward")


def _rows(path: Path) -> list[tuple]:
    with open(path) as handle:
        return sorted(tuple(row.get(k, "") for k in COLUMNS) for row in csv.DictReader(handle))


def test_without_ray_the_backend_names_the_extra(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    assert main(["evaluate", "--system", "straight", "--episodes", "1", "--backend", "ray"]) == 2
    error = capsys.readouterr().err.strip().splitlines()[-1]
    assert "pip install 'monoavoid[ray]'" in error and "--backend local" in error


def test_an_address_without_ray_backend_is_refused():
    with pytest.raises(ValueError, match="--address names a Ray cluster: use it with --backend ray"):
        EvaluateConfig(system=STRAIGHT, address="127.0.0.1:6379")


@pytest.mark.slow
def test_ray_and_local_backends_give_identical_rows(tmp_path):
    pytest.importorskip("ray")
    for backend in ("local", "ray"):
        evaluate(EvaluateConfig(system=STRAIGHT, episodes=50, seed=4000, workers=2, backend=backend,
                                csv_path=str(tmp_path / f"{backend}.csv")))
    local, ray_rows = _rows(tmp_path / "local.csv"), _rows(tmp_path / "ray.csv")
    assert len(local) == 50 and [r[0] for r in local] == [str(s) for s in sorted(range(4000, 4050), key=str)]
    assert ray_rows == local


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ray(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(Path(sys.executable).with_name("ray")), *args], capture_output=True, text=True,
                          timeout=120)


@pytest.mark.slow
def test_killing_a_ray_worker_mid_evaluation_loses_and_duplicates_nothing(tmp_path):
    pytest.importorskip("ray")
    port = _free_port()
    env = {**os.environ, "RAY_worker_niceness": "0"}
    head = subprocess.run([str(Path(sys.executable).with_name("ray")), "start", "--head", "--node-ip-address",
                           "127.0.0.1", "--port", str(port), "--num-cpus", "2", "--include-dashboard=false",
                           "--disable-usage-stats"], capture_output=True, text=True, timeout=180, env=env)
    assert head.returncode == 0, head.stderr
    csv_path = tmp_path / "killed.csv"
    evaluation = None
    try:
        evaluation = subprocess.Popen(
            [sys.executable, "-m", "monoavoid.cli", "evaluate", "--system", "straight", "--depth", "true",
             "--episodes", "30", "--seed", "4100", "--workers", "2", "--backend", "ray", "--address",
             f"127.0.0.1:{port}", "--csv", str(csv_path), "--json", str(tmp_path / "killed.json")],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 240
        while not (csv_path.exists() and len(csv_path.read_text().splitlines()) > 4):
            assert time.monotonic() < deadline and evaluation.poll() is None, "the evaluation never got going"
            time.sleep(0.5)
        workers = subprocess.run(["pgrep", "-f", "ray::_Worker"], capture_output=True, text=True).stdout.split()
        assert workers, "no Ray actor process found"
        os.kill(int(workers[0]), signal.SIGKILL)
        _, stderr = evaluation.communicate(timeout=300)
        assert evaluation.returncode == 0, stderr[-2000:]
        assert "died" in stderr  # the driver saw the actor go and started another
    finally:
        if evaluation is not None and evaluation.poll() is None:
            evaluation.kill()
        _ray("stop", "--force")
    with open(csv_path) as handle:
        rows = list(csv.DictReader(handle))
    seeds = [int(r["seed"]) for r in rows]
    assert sorted(seeds) == list(range(4100, 4130))  # every episode once: none lost, none twice
    assert all(r["outcome"] in ("completed", "collision", "out_of_bounds", "timeout") for r in rows)  # rerun, not error


def test_the_default_install_does_not_pull_ray():
    import tomllib

    project = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())["project"]
    lean = [*project["dependencies"], *project["optional-dependencies"]["test"],
            *project["optional-dependencies"]["lint"]]
    assert not [d for d in lean if d.lower().startswith("ray")]
    assert project["optional-dependencies"]["ray"] == ["ray==2.61.0"]


@pytest.mark.slow
def test_a_local_evaluation_never_imports_ray():
    code = ("import sys; from monoavoid.cli import main; "
            "main(['evaluate', '--system', 'straight', '--depth', 'true', '--episodes', '1', '--workers', '1', "
            "'--json', sys.argv[1]]); assert 'ray' not in sys.modules, 'ray imported'")
    with_tmp = Path(os.environ.get("TMPDIR", "/tmp")) / f"no_ray_{os.getpid()}.json"
    result = subprocess.run([sys.executable, "-c", code, str(with_tmp)], capture_output=True, text=True, timeout=120)
    with_tmp.unlink(missing_ok=True)
    assert result.returncode == 0, result.stderr[-1500:]
