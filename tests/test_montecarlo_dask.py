"""run_montecarlo over a Dask cluster (the dask extra): a real LocalCluster of worker processes on loopback."""

from __future__ import annotations

import socket

import numpy as np
import pytest

distributed = pytest.importorskip("distributed", reason="the dask extra (a dev dependency) is not installed")

from offboard.montecarlo import main, run_montecarlo  # noqa: E402

KW = dict(duration=0.5, seed=7, chunk=50)


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None, silence_logs=40) as c:
        yield c


def test_a_local_cluster_run_of_200_vehicles_equals_the_local_run(cluster):
    local = run_montecarlo(["erlsm", "hpc-erlsm"], 200, **KW)
    seen = []
    with distributed.Client(cluster, set_as_default=False) as client, distributed.get_task_stream(client) as ts:
        remote = run_montecarlo(["erlsm", "hpc-erlsm"], 200, scheduler=client,
                                on_chunk=lambda name, done, n: seen.append((name, done, n)), **KW)
        assert client.status == "running"              # a Client given is the caller's: left open
    for name in ("erlsm", "hpc-erlsm"):
        a, b = local.results[name], remote.results[name]
        assert a.rms.shape == (200, 6) and np.all(np.isfinite(a.rms))
        assert np.array_equal(a.rms, b.rms) and np.array_equal(a.diverged, b.diverged)
        assert a.causes == b.causes and np.array_equal(a.saturation, b.saturation)
        # the progress: a call per chunk (4 of 50), counting up to 200, whatever order they finished in
        assert [d for s, d, _ in seen if s == name] == [50, 100, 150, 200]
    assert all(n == 200 for _, _, n in seen)
    a, b = local.to_json(), remote.to_json()
    assert a["per_vehicle"] == b["per_vehicle"] and a["draws"] == b["draws"]
    # the cluster's workers flew them: one task per chunk per stack
    flown = [t for t in ts.data if "_fly_chunk" in t["key"]]
    assert len(flown) == 8 and {t["worker"] for t in flown} <= set(cluster.scheduler_info["workers"])


def test_the_cli_takes_a_scheduler_address(cluster, tmp_path, capsys):
    out = tmp_path / "mc.json"
    assert main(["--stacks", "erlsm", "--n", "20", "--duration", "0.3", "--chunk", "5",
                 "--scheduler", cluster.scheduler_address, "--json", str(out), "--no-progress"]) == 0
    text = capsys.readouterr()
    assert "RMS position error" in text.out and "erlsm: 20 flights" in text.err
    local = run_montecarlo(["erlsm"], 20, duration=0.3, seed=1, chunk=5)
    import json

    assert json.loads(out.read_text())["per_vehicle"] == json.loads(json.dumps(local.to_json()["per_vehicle"]))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_bad_or_unreachable_scheduler_is_a_clear_error(capsys, monkeypatch):
    import offboard.montecarlo as mc

    with pytest.raises(ValueError, match="not a Dask scheduler address"):
        run_montecarlo(["erlsm"], 2, duration=0.1, scheduler="tcp://nohost")
    with pytest.raises(ValueError, match="not both"):
        run_montecarlo(["erlsm"], 2, duration=0.1, scheduler="tcp://127.0.0.1:1", workers=2)
    monkeypatch.setattr(mc, "SCHEDULER_TIMEOUT_S", 2.0)
    port = _free_port()
    with pytest.raises(ConnectionError, match=f"cannot reach the Dask scheduler at tcp://127.0.0.1:{port}"):
        run_montecarlo(["erlsm"], 2, duration=0.1, scheduler=f"tcp://127.0.0.1:{port}")
    assert main(["--stacks", "erlsm", "--n", "2", "--duration", "0.1", "--no-progress",
                 "--scheduler", f"tcp://127.0.0.1:{port}"]) == 2
    assert "cannot reach the Dask scheduler" in capsys.readouterr().err
