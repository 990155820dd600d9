"""``heliform formation show`` called in-process."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from heliform.formation_cli import main

PNG = b"\x89PNG\r\n\x1a\n"
DOC = {
    "name": "vee",
    "slots": [
        {"helicopter": "1", "scheme": "leader"},
        {"helicopter": "2", "scheme": "l-alpha", "leaders": ["1"], "l": 5, "alpha": 1.5708, "z": 0, "psi": 0},
        {
            "helicopter": "3",
            "scheme": "l-l",
            "leaders": ["2", "1"],
            "l1": 5,
            "l2": 7.07,
            "beta": 1.5708,
            "psi": 0,
        },
    ],
}


@pytest.mark.parametrize("which", ["grid", "cube"])
def test_paper_formations(which: str, tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / f"{which}.png"
    assert main(["show", "--paper", which, "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == PNG
    text = capsys.readouterr().out
    assert f"formation {which}" in text
    assert all(f"\n{h} " in text for h in "12345678")


def test_json_and_yaml_files(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    f = tmp_path / "vee.json"
    f.write_text(json.dumps(DOC))
    out = tmp_path / "vee.png"
    assert main(["show", "--file", str(f), "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == PNG
    text = capsys.readouterr().out
    assert "-5.00" in text  # helicopter 3 is 5 m behind helicopter 2
    y = tmp_path / "vee.yaml"
    import yaml

    y.write_text(yaml.safe_dump(DOC))
    assert main(["show", "--file", str(y)]) == 0


def _bad(tmp_path: Path, doc: object, capsys) -> str:  # type: ignore[no-untyped-def]
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(doc))
    assert main(["show", "--file", str(f)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    return err


def test_unknown_key_named(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    doc = json.loads(json.dumps(DOC))
    doc["slots"][1]["lenght"] = 5
    assert "slots[1].lenght" in _bad(tmp_path, doc, capsys)


def test_missing_key_named(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    doc = json.loads(json.dumps(DOC))
    del doc["slots"][2]["l2"]
    err = _bad(tmp_path, doc, capsys)
    assert err.startswith(f"heliform formation: {tmp_path / 'bad.json'}: slots[2].l2: ")
    assert err.count("slots[2].l2") == 1


def test_mesh_rule_violation_names_helicopter_and_rule(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    doc = json.loads(json.dumps(DOC))
    doc["slots"] = doc["slots"][:2]
    doc["slots"][1]["l"] = 1.0  # closer than the 2.5 m minimum separation
    err = _bad(tmp_path, doc, capsys)
    assert "helicopter 2" in err and "minimum separation" in err
    doc = json.loads(json.dumps(DOC))
    doc["slots"][2]["beta"] = 0.0
    err = _bad(tmp_path, doc, capsys)
    assert "helicopter 3" in err and "beta" in err


def test_a_mission_files_formations(capsys) -> None:  # type: ignore[no-untyped-def]
    cube = Path(__file__).resolve().parents[1] / "examples" / "paper-cube.yaml"
    assert main(["show", "--mission", str(cube)]) == 0  # its initial formation, the planar grid
    rows = {ln.split()[0]: ln.split() for ln in capsys.readouterr().out.splitlines()[3:]}
    assert rows["5"][-4:] == ["-10.00", "0.00", "0.00", "0.00"]
    assert main(["show", "--mission", str(cube), "--formation", "cube"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("formation cube: 8 helicopters")
    rows = {ln.split()[0]: ln.split() for ln in out.splitlines()[3:]}
    assert rows["5"][-4:] == ["-5.00", "0.00", "-5.00", "5.00"]  # 5 m above helicopter 4
    assert main(["show", "--mission", str(cube), "--formation", "vee"]) == 2
    assert "paper-cube.yaml: unknown formation 'vee'; known: cube, grid" in capsys.readouterr().err
    assert main(["show", "--paper", "cube", "--formation", "cube"]) == 2
    assert "--formation names a formation of --mission" in capsys.readouterr().err


def test_unreadable_or_invalid_files(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    assert main(["show", "--mission", str(tmp_path / "m.yaml")]) == 2
    assert "m.yaml" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text("format_version: 1\nfleet: []\n", encoding="utf-8")
    assert main(["show", "--mission", str(bad)]) == 2
    assert "bad.yaml" in capsys.readouterr().err  # the mission check's findings, by file
    assert main(["show", "--file", str(tmp_path / "missing.json")]) == 2
    assert "missing.json" in capsys.readouterr().err


def test_every_formation_of_a_mission(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    line4 = Path(__file__).resolve().parents[1] / "examples" / "line-4.yaml"
    out = tmp_path / "shape.png"
    assert main(["show", "--mission", str(line4), "--all", "--out", str(out)]) == 0
    trail, echelon = capsys.readouterr().out.split("\n\nformation ")  # the file's order, a table each
    assert trail.startswith("formation trail: 4 helicopters") and echelon.startswith("echelon: 4 helicopters")
    rows = {ln.split()[0]: ln.split() for ln in echelon.splitlines()[3:]}
    assert rows["2"][-4:] == ["-3.54", "3.54", "0.00", "0.00"]  # 5 m behind-right of the lead (135°)
    for name in ("trail", "echelon"):
        assert (tmp_path / f"shape-{name}.png").read_bytes()[:8] == PNG
    assert not out.exists()
    assert main(["show", "--paper", "grid", "--all"]) == 2
    assert "--all shows every formation of --mission" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # one formation or all of them
        main(["show", "--mission", str(line4), "--all", "--formation", "trail"])
