"""Configuration from files: gain files (``--gains PATH.toml``) and run files (``run --config``)."""

import dataclasses
import json

import pytest

import lwhr_qp
from lwhr_qp.cli import main
from lwhr_qp.config import load_gains_file
from lwhr_qp.controller import GAIN_SETS
from lwhr_qp.errors import ConfigError

GAIN_FILE = 'kp_o = [120.0, 110.0, 100.0]\nkd_z = 60\n'


def test_gain_file_sets_its_keys_and_tuned_the_rest(tmp_path):
    f = tmp_path / "g.toml"
    f.write_text(GAIN_FILE)
    g = load_gains_file(f)
    t = GAIN_SETS["tuned"]
    assert g.kp_o == (120.0, 110.0, 100.0) and g.kd_z == 60.0
    for k in ("kp_z", "kd_o", "kp_i", "kd_i", "kd_x", "accel_feedback", "accel_filter_hz"):
        assert getattr(g, k) == getattr(t, k), k  # unnamed keys: the tuned set's
    (tmp_path / "b.toml").write_text('base = "paper"\nkd_i = [60, 0, 0]\n')
    b = load_gains_file(tmp_path / "b.toml")
    assert b == dataclasses.replace(GAIN_SETS["paper"], kd_i=(60.0, 0.0, 0.0)) == GAIN_SETS["minimal"]


@pytest.mark.parametrize(
    "text, key",
    [
        ("kq_z = 1\n", "kq_z"),  # unknown key
        ('kp_z = "high"\n', "kp_z"),  # wrong type
        ("kp_z = [1, 2, 3]\n", "kp_z"),  # a vector for a scalar
        ("kp_o = [1, 2]\n", "kp_o"),  # wrong length
        ("kd_o = [1, nan, 2]\n", "kd_o[1]"),  # non-finite
        ("kp_i = [-5, 0, 0]\n", "kp_i[0]"),  # negative
        ("accel_filter_hz = 0\n", "accel_filter_hz"),
        ('base = "soft"\n', "base"),
        ("kp_z = true\n", "kp_z"),
    ],
)
def test_bad_gain_file_names_file_and_key(tmp_path, capsys, text, key):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as exc:
        load_gains_file(f)
    assert exc.value.key == key and exc.value.source == str(f)
    out = tmp_path / "o"
    assert main(["run", "--quiet", "--duration", "0.01", "--gains", str(f), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(f) in err and f"'{key}'" in err
    assert not (out / "metrics.json").exists()


def test_gain_file_through_cli_and_api_is_the_dict(tmp_path, capsys):
    f = tmp_path / "g.toml"
    f.write_text(GAIN_FILE)
    kw = dict(course="flat", duration=0.3)
    by_dict = lwhr_qp.run(gains={"kp_o": (120, 110, 100), "kd_z": 60}, **kw)
    by_path = lwhr_qp.run(gains=f, **kw)
    by_str = lwhr_qp.run(gains=str(f), **kw)
    expect = dataclasses.asdict(dataclasses.replace(GAIN_SETS["tuned"], kp_o=(120.0, 110.0, 100.0), kd_z=60.0))
    for r in (by_path, by_str):
        assert r.metrics["gains"] == {k: list(v) if isinstance(v, tuple) else v for k, v in expect.items()}
        assert r.metrics["distance_m"] == by_dict.metrics["distance_m"]
        assert r.metrics["max_abs_orientation_error_deg"] == by_dict.metrics["max_abs_orientation_error_deg"]
    out = tmp_path / "o"
    assert main(["run", "--quiet", "--course", "flat", "--duration", "0.3", "--gains", str(f), "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["gains"] == by_path.metrics["gains"] and m["distance_m"] == by_dict.metrics["distance_m"]


def test_evaluate_takes_a_gain_file(tmp_path):
    from lwhr_qp.studies.evaluate import parse_gain_sets

    f = tmp_path / "g.toml"
    f.write_text(GAIN_FILE)
    assert parse_gain_sets(f"tuned,{f}") == ["tuned", str(f)]
    (tmp_path / "bad.toml").write_text("kp_z = -1\n")
    with pytest.raises(ConfigError, match="kp_z"):
        parse_gain_sets(f"tuned,{tmp_path / 'bad.toml'}")
