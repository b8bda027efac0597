"""FieldCal's own folders follow the platform's conventions, or FIELDCAL_HOME."""

import sys

import pytest

from app.paths import UserFolders, user_folders


def test_fieldcal_home_puts_data_config_and_logs_in_one_folder(tmp_path, monkeypatch):
    monkeypatch.setenv("FIELDCAL_HOME", str(tmp_path))
    assert user_folders() == UserFolders(tmp_path, tmp_path, tmp_path / "logs")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the XDG layout is Linux's")
def test_without_it_the_xdg_folders_are_used(tmp_path, monkeypatch):
    monkeypatch.delenv("FIELDCAL_HOME", raising=False)
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "data"))
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state"))
    folders = user_folders()
    assert folders.data == tmp_path / "data" / "FieldCal"
    assert folders.config == tmp_path / "config" / "FieldCal"
    assert folders.logs == tmp_path / "state" / "FieldCal" / "log"
