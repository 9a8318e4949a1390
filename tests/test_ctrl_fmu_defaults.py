"""Issue 22, family 2: an FMU's own parameter defaults are the plant unless the user
overrides them. ``pneumatic-servo run --fmu B.fmu`` with B built by ``pneumatic-plant
build --params`` (mass 3.36 kg) used to set Table 1 on it and report M = 2.14 kg."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from controller.cli import main as servo_main
from controller.plant import FmuPlant, InProcessPlant, PlantError, fmu_defaults
from plant_fmu.params import PlantParams

BAKED = {"mass": 3.36, "c_fill": 2.0e-6, "f_static_pos": 60.0}


@pytest.fixture(scope="module")
def baked_fmu(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from plant_fmu.cli import main as plant_main

    d = tmp_path_factory.mktemp("baked")
    (d / "b.toml").write_text("[plant]\n" + "".join(f"{k} = {v!r}\n"
                                                    for k, v in BAKED.items()))
    assert plant_main(["build", "--params", str(d / "b.toml"), "--out", str(d / "B.fmu")]) == 0
    return d / "B.fmu"


def test_fmu_defaults_are_the_baked_plant(baked_fmu: Path) -> None:
    got = fmu_defaults(baked_fmu).flat()
    want = PlantParams.from_flat(BAKED).flat()
    assert got == want


def test_an_fmu_plant_without_params_simulates_its_own_defaults(baked_fmu: Path) -> None:
    cmds = [(1, 0, 0, 1)] * 150 + [(0, 0, 0, 0)] * 100 + [(0, 1, 1, 0)] * 150
    with FmuPlant(baked_fmu) as fp, InProcessPlant(PlantParams.from_flat(BAKED)) as ip:
        assert fp.params.mass == 3.36
        fp.reset()
        ip.reset()
        a = np.array([[m.y, m.pa, m.pb] for m in (fp.step(c) for c in cmds)])
        b = np.array([[m.y, m.pa, m.pb] for m in (ip.step(c) for c in cmds)])
    assert np.abs(a[:, 0] - b[:, 0]).max() < 1e-9
    assert np.abs(a[:, 1:] - b[:, 1:]).max() < 1e-3


def _run(tmp_path: Path, name: str, *extra: str) -> dict:
    out = tmp_path / name
    code = servo_main(["run", "--controller", "smc3", "--trajectory", "multistep:100",
                       "--out", str(out), *extra])
    assert code == 0
    return json.loads((out / "metrics.json").read_text())


def test_run_with_a_baked_fmu_simulates_and_reports_its_mass(baked_fmu: Path, tmp_path: Path,
                                                              capsys) -> None:
    m = _run(tmp_path, "fmu", "--fmu", str(baked_fmu))
    out = capsys.readouterr().out
    assert m["mass_kg"] == 3.36 and "M = 3.36 kg" in out, out
    # the same plant in process, given as a parameters file: the same run
    p = tmp_path / "b.toml"
    p.write_text("[plant]\n" + "".join(f"{k} = {v!r}\n" for k, v in BAKED.items()))
    ref = _run(tmp_path, "inproc", "--backend", "inprocess", "--params", str(p))
    assert m["itae"] == pytest.approx(ref["itae"], rel=1e-6)
    assert m["sps"] == pytest.approx(ref["sps"], rel=1e-9)


def test_a_parameters_file_overrides_only_its_keys_of_the_fmu_defaults(
        baked_fmu: Path, tmp_path: Path, capsys) -> None:
    p = tmp_path / "m.toml"
    p.write_text("[plant]\nmass = 2.5\n")
    m = _run(tmp_path, "over", "--fmu", str(baked_fmu), "--params", str(p))
    out = capsys.readouterr().out
    assert m["mass_kg"] == 2.5
    assert "c_fill = 2e-06" in out and "mass = 2.5" in out, out  # the rest stays baked
    m2 = _run(tmp_path, "mass", "--fmu", str(baked_fmu), "--mass", "1.5")
    assert m2["mass_kg"] == 1.5


def test_fmu_with_another_backend_is_refused(baked_fmu: Path, tmp_path: Path, capsys) -> None:
    code = servo_main(["run", "--controller", "smc3", "--backend", "inprocess", "--fmu",
                       str(baked_fmu), "--out", str(tmp_path / "o")])
    assert code == 2
    err = capsys.readouterr().err
    assert "--fmu" in err and "--backend fmu" in err and err.count("\n") == 1, err
    assert not (tmp_path / "o").exists()


def test_an_fmu_whose_defaults_leave_physics_is_named(tmp_path: Path, baked_fmu: Path) -> None:
    import zipfile

    bad = tmp_path / "bad.fmu"
    with zipfile.ZipFile(baked_fmu) as zin, zipfile.ZipFile(bad, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                text = data.decode()
                i = text.index('name="mass"')
                j = text.index('start="', i) + len('start="')
                k = text.index('"', j)
                data = (text[:j] + "-1.0" + text[k:]).encode()
            zout.writestr(item, data)
    with pytest.raises(PlantError, match=r"bad\.fmu.*mass = -1\.0"):
        fmu_defaults(bad)


def test_an_fmu_whose_stroke_misses_the_default_start_is_named(tmp_path: Path,
                                                                capsys) -> None:
    from plant_fmu.build import build_fmu

    fmu = build_fmu(tmp_path / "S.fmu", params=PlantParams.from_flat({"stroke": 0.2}))
    code = servo_main(["run", "--controller", "smc3", "--fmu", str(fmu), "--out",
                       str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1, err
    assert "--fmu" in err and "S.fmu" in err and "stroke 0.2 m" in err, err
    assert "--trajectory" in err, err
    # inside the stroke it runs; the plant's own default start is mid-stroke
    assert servo_main(["run", "--controller", "smc3", "--fmu", str(fmu), "--trajectory",
                       "multistep:-100", "--y-start", "0.15", "--out", str(tmp_path / "o")]) == 0
    with FmuPlant(fmu) as plant:
        assert plant.initial.y0 == 0.1
