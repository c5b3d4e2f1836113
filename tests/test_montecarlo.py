"""The Monte-Carlo runner (offboard.montecarlo): seeded variations, distributions, failures, the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from offboard.controllers.registry import UnknownController
from offboard.montecarlo import NO_VARIATIONS, Variations, main, run_montecarlo

STACKS = ["erlsm", "hpc-erlsm"]


def test_quick_run_gives_distributions_and_failure_counts():
    res = run_montecarlo(STACKS, 4, duration=1.0, seed=1)
    assert res.stacks == STACKS and res.n == 4
    summ = res.summary()
    for s in STACKS:
        st = res.results[s]
        assert st.rms.shape == (4, 6) and st.rms_position.shape == (4,) and st.diverged.shape == (4,)
        sm = summ[s]
        assert sm["n"] == 4 and 0 <= sm["failures"] <= 4
        assert sum(sm["failure_causes"].values()) == sm["failures"]
        r = sm["rms_position_m"]
        if sm["failures"] < 4:
            assert 0.0 <= r["median"] <= r["p90"] <= r["worst"]
            assert r["worst"] == pytest.approx(st.flown.max())
        else:
            assert r["median"] is None
    text = res.table()
    assert "median" in text and "erlsm" in text and "hpc-erlsm" in text
    js = json.loads(json.dumps(res.to_json()))
    assert js["summary"]["erlsm"]["n"] == 4 and len(js["per_vehicle"]["hpc-erlsm"]["rms_position"]) == 4
    assert len(js["draws"]["mass"]) == 4


def test_same_seed_same_draws_and_results():
    a = run_montecarlo(["erlsm"], 3, duration=0.5, seed=7)
    b = run_montecarlo(["erlsm"], 3, duration=0.5, seed=7)
    c = run_montecarlo(["erlsm"], 3, duration=0.5, seed=8)
    assert np.array_equal(a.draws.mass, b.draws.mass) and np.array_equal(a.draws.wind, b.draws.wind)
    assert np.array_equal(a.results["erlsm"].rms, b.results["erlsm"].rms)
    assert not np.array_equal(a.draws.mass, c.draws.mass)


def test_draws_are_in_range_and_do_not_depend_on_n():
    v = Variations()
    d4, d50 = v.draw(4, 3), v.draw(50, 3)
    assert np.array_equal(d50.mass[:4], d4.mass) and np.array_equal(d50.delay[:4], d4.delay)
    assert np.all((d50.mass >= 0.7) & (d50.mass <= 1.3)) and np.all((d50.inertia >= 0.7) & (d50.inertia <= 1.3))
    speed = np.linalg.norm(d50.wind, axis=1)
    assert np.all(speed <= 1.0) and np.all(d50.wind[:, 2] == 0.0)
    assert np.all((d50.delay >= 0.0) & (d50.delay <= 0.010))
    assert np.all((d50.gust_std >= 0.0) & (d50.gust_std <= 0.3)) and np.all(d50.noise_scale <= 1.0)
    z = NO_VARIATIONS.draw(5, 1)
    assert np.all(z.mass == 1.0) and np.all(z.wind == 0.0) and np.all(z.delay == 0.0)
    with pytest.raises(ValueError):
        Variations(mass=1.5)


def test_nominal_vehicles_fly_identically():
    res = run_montecarlo(["hpc-erlsm"], 3, duration=0.5, seed=1, variations=NO_VARIATIONS,
                         perturbations=["sine"])
    r = res.results["hpc-erlsm"].rms
    assert np.array_equal(r[0], r[1]) and np.array_equal(r[1], r[2])
    assert res.perturbations == ["sine"]


def test_unknown_stack_is_an_error():
    with pytest.raises(UnknownController):
        run_montecarlo(["erlsm", "no-such-stack"], 2, duration=0.1)


def test_cli(tmp_path, capsys):
    out = tmp_path / "mc.json"
    rc = main(["--stacks", "erlsm", "--n", "2", "--duration", "0.5", "--seed", "1", "--json", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "RMS position error" in text and "erlsm" in text
    data = json.loads(out.read_text())
    assert data["n"] == 2 and data["stacks"] == ["erlsm"] and data["seed"] == 1
    assert main(["--stacks", "erlsm,bogus", "--n", "2"]) == 2
    assert "unknown controller 'bogus'" in capsys.readouterr().err
    assert main(["--stacks", "erlsm", "--perturbation", "nonsense"]) == 2
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0


def test_worker_processes_give_the_same_numbers():
    kw = dict(duration=0.3, seed=2, chunk=2)
    a = run_montecarlo(["erlsm"], 4, workers=1, **kw)
    b = run_montecarlo(["erlsm"], 4, workers=2, **kw)
    assert np.array_equal(a.results["erlsm"].rms, b.results["erlsm"].rms)
    assert a.results["erlsm"].causes == b.results["erlsm"].causes
