"""The headless demo runs the real pipeline end to end and prints the Table 4 layout."""

import pytest

from app.cli import main


def test_demo_prints_the_self_verification_table(capsys):
    assert main(["demo", "--headless", "--seed", "3"]) == 0
    out = capsys.readouterr().out
    assert "Self-verification (mm)" in out
    assert out.count("all passed") == 4  # every posture's quality gates
    for label in ("Average", "Combined", "χ²", "Posture advisor"):
        assert label in out


def test_demo_reports_postures_it_cannot_solve(capsys):
    # 0.1 s at 50 Hz is 5 revolutions: too few for any receiver, so nothing is solved.
    assert main(["demo", "--headless", "--seconds", "0.1"]) == 1
    out = capsys.readouterr().out
    assert "not solved" in out
    assert "receivers usable" in out


def test_demo_rejects_impossible_options():
    with pytest.raises(SystemExit) as info:
        main(["demo", "--headless", "--rate", "0"])
    assert info.value.code == 2
