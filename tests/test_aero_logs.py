"""The published Quanser Aero logs (../shared/data/quanser_aero, never in the repository): the
shipped mappings read every run, and no file, in any combination or mapping, against any rig,
ends in anything but a Log or one line. Skips, saying where the logs come from, when absent."""
from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

import heli_jax as hj
from heli_jax.identify import aero_data
from heli_jax.identify.log_checks import Allow, check_log
from heli_jax.identify.log_mapping import load_mapping, mapping_from_dict
from heli_jax.identify.log_sources import read_logs, read_run
from heli_jax.identify.logs import join_logs, read_log

DATA = aero_data.find()
pytestmark = pytest.mark.skipif(DATA is None, reason=aero_data.where_to_get())
# The Aero's hardware as the thesis and Quanser state it: +-24 V on both rotors, a 500 Hz
# loop, 2048/4096-count encoders, a free yaw, no pitch range stated.
AERO = dataclasses.replace(hj.get_rig("quanser_2dof"), name="aero_test", v_max=(24.0, 24.0),
                           encoder_counts=(2048, 4096), pitch_range=None, control_rate=500.0)
RIGS = (AERO, hj.get_rig("quanser_2dof"), hj.get_rig("paper"))


def _mapping(run):
    return load_mapping(aero_data.MAPPINGS[run])


def test_the_shipped_mappings_read_every_run():
    runs = read_logs([str(DATA / r) for r in aero_data.RUNS],
                     [str(aero_data.MAPPINGS[r]) for r in aero_data.RUNS], min_samples=10)
    assert [r.n_samples for r in runs] == [17501, 15001, 15001]
    assert all(r.dt == pytest.approx(0.002) for r in runs)
    assert runs[0].rates is None and runs[1].rates is not None
    # The open-loop yaw turns freely through -1.8 ... 7.0 rad; the voltage steps 0 ... 10 V.
    assert runs[0].y[:, 1].min() == pytest.approx(-1.83, abs=0.01)
    assert runs[0].y[:, 1].max() == pytest.approx(6.98, abs=0.01)
    assert runs[0].V.min() == 0.0 and runs[0].V.max() == 10.0
    checked = [check_log(r, AERO) for r in runs]
    assert checked[0] is runs[0]                # nothing to change in the open-loop run
    for r in checked[1:]:                       # commands before the +-24 V saturation
        assert np.abs(r.V).max() == 24.0 and len(r.notes) == 1
        assert "V_y beyond +-24 V" in r.notes[0] and "clipped" in r.notes[0]
    log = join_logs(checked)
    assert log.n_samples == 47503 and len(log.names) == 3 and log.rates is None
    assert "logged rates dropped" in log.notes[-1]


def _variants(run):
    """The shipped mapping and ways to get it wrong: rows, files, units, signs, kinds."""
    base = {k: {"row": s.row, "file": s.file} for k, s in _mapping(run).signals.items()
            if k != "t"}
    out = [base, {**base, "t": {"scale": 1e3}},                         # seconds as ms
           {k: {**v, "scale": 180 / np.pi} if k in ("theta", "alpha") else v
            for k, v in base.items()},                                   # radians as degrees
           {k: {**v, "row": v["row"] + 1} for k, v in base.items()},   # rows off by one
           {k: {**v, "sign": -1} for k, v in base.items()},
           {k: {"row": v["row"]} for k, v in base.items()},             # no file names
           {k: {"row": v["row"], "variable": "ans"} for k, v in base.items()},
           {k: {"column": k} for k in ("theta", "alpha", "V_p", "V_y")}]
    other = "nominal_pd" if run == "open_loop" else "open_loop"
    out.append({k: {"row": s.row, "file": s.file} for k, s in _mapping(other).signals.items()
                if k != "t"})
    return out


def _outcome(fn):
    try:
        fn()
        return "ok"
    except ValueError as e:                     # a LogError is a ValueError
        assert str(e) and "\n" not in str(e), str(e)
        return "refused"


def test_every_file_combination_and_mapping_is_a_log_or_one_line(monkeypatch):
    import functools
    import scipy.io
    # Each file is parsed once (the reader only indexes what loadmat returns).
    monkeypatch.setattr(scipy.io, "loadmat", functools.lru_cache(maxsize=None)(scipy.io.loadmat))
    outcomes = {"ok": 0, "refused": 0}
    files = {run: [DATA / run / f for f in names] for run, names in aero_data.RUNS.items()}
    for run, paths in files.items():
        variants = _variants(run)
        subsets = [c for n in range(1, len(paths) + 1) for c in itertools.combinations(paths, n)]
        for subset in subsets:
            spec = ",".join(map(str, subset))
            for m in variants:
                def go():
                    log = read_run(spec, mapping_from_dict(m, "variant"), min_samples=10)
                    for rig in RIGS:
                        outcomes[_outcome(lambda: check_log(log, rig))] += 1
                outcomes[_outcome(go)] += 1
        outcomes[_outcome(lambda: read_run(str(DATA / run)))] += 1   # .mat without a mapping
        for p in paths:                         # a .mat file read as a CSV
            outcomes[_outcome(lambda: read_log(p))] += 1
    # Files of different runs do not share a time base (35 s against 30 s), or do (PD, PID).
    for a, b in itertools.combinations([p for ps in files.values() for p in ps], 2):
        for m in (_mapping("open_loop"), _mapping("nominal_pd")):
            outcomes[_outcome(lambda: read_run(f"{a},{b}", m))] += 1
    assert outcomes["ok"] > 50 and outcomes["refused"] > 200, outcomes


def test_files_of_different_runs_do_not_join():
    m = mapping_from_dict({"theta": {"file": "measurements.mat", "row": 1},
                           "alpha": {"file": "measurements.mat", "row": 2},
                           "V_p": {"file": "test_input.mat", "row": 1},
                           "V_y": {"file": "test_input.mat", "row": 2}})
    spec = f"{DATA / 'nominal_pd' / 'measurements.mat'},{DATA / 'open_loop' / 'test_input.mat'}"
    with pytest.raises(ValueError, match="test_input.mat and .*measurements.mat do not share a "
                       "time base: 17501 samples \\(0 ... 35 s\\) against 15001"):
        read_run(spec, m)


def test_wrong_units_on_the_real_logs_are_refused_with_the_flag():
    pd = read_run(str(DATA / "nominal_pd"), _mapping("nominal_pd"))
    degrees = dataclasses.replace(pd, y=np.rad2deg(pd.y), rates=np.rad2deg(pd.rates))
    with pytest.raises(ValueError, match="theta spans .* in degrees.*--allow-angles"):
        check_log(degrees, AERO)
    with pytest.raises(ValueError, match="theta_dot disagrees .* in degrees per second"):
        check_log(dataclasses.replace(pd, rates=np.rad2deg(pd.rates)), AERO)
    ms = dataclasses.replace(pd, t=pd.t * 1e3, dt=pd.dt * 1e3)
    with pytest.raises(ValueError, match="1000x the rig's loop period .*--allow-step"):
        check_log(ms, AERO)
    # The open-loop yaw, a free axis, winds through 8.8 rad: not an angle out of range.
    ol = read_run(str(DATA / "open_loop"), _mapping("open_loop"))
    assert check_log(ol, AERO, Allow()) is ol


def test_the_cli_refuses_a_wrong_mapping_in_one_line(tmp_path, capsys):
    from tuning import identify as cli
    out = tmp_path / "out"
    args = ["--data", str(DATA / "open_loop"), "--mapping",
            str(aero_data.MAPPINGS["nominal_pd"]), "--out", str(out), "--no-progress"]
    assert cli.main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("tuning.identify: error: ") and "\n" not in err
    assert "has no file 'measurements.mat'" in err and not out.exists()
    assert cli.main(["--data", str(DATA / "open_loop"), "--out", str(out)]) == 2
    assert "needs --mapping" in capsys.readouterr().err and not out.exists()


@pytest.mark.slow
def test_the_cli_reaches_the_fit_on_the_aero_runs(tmp_path):
    from tuning import identify as cli
    rig = tmp_path / "aero.toml"
    hj.save_rig(AERO, rig)
    args = ["--rig-file", str(rig), "--out", str(tmp_path / "out"), "--max-iter", "2",
            "--no-progress"]
    for run in aero_data.RUNS:
        args += ["--data", str(DATA / run), "--mapping", str(aero_data.MAPPINGS[run])]
    assert cli.main(args) == 0
    assert (tmp_path / "out" / "identify.json").is_file()
