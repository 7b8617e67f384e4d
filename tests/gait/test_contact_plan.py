"""A plan that needs more gripper wrench than the grasp allows stops with exit 3, naming
the stage, the leg, the component and by how much, and writes nothing."""

from ideal_drive import ideal_drive_text

from kamambare import cli


def test_too_weak_a_grasp_is_exit_3_and_writes_nothing(tmp_path, capsys):
    text = ideal_drive_text()
    start = text.index("bending_Nm = ")
    end = text.index("\n", start)
    f = tmp_path / "weak.toml"
    f.write_text(text[:start] + "bending_Nm = 1.0" + text[end:])
    out = tmp_path / "out"
    assert cli.main(["plan", "--scenario", str(f), "--out", str(out), "--jobs", "1", "--no-plots",
                     "--no-replay"]) == 3
    err = capsys.readouterr().err
    assert "stage I" in err and "leg" in err and "bending moment" in err and "exceeds its bound by at least" in err
    assert not out.exists()
