"""Where FieldCal keeps its own files: user data (crash recovery), configuration (recent
projects) and logs, each in the folder the platform's conventions give it (platformdirs):

* Linux: ``~/.local/share/FieldCal``, ``~/.config/FieldCal``, ``~/.local/state/FieldCal/log``
* Windows: ``%LOCALAPPDATA%\\FieldCal`` (configuration and logs beneath it)
* macOS: ``~/Library/Application Support/FieldCal``, ``~/Library/Logs/FieldCal``

``FIELDCAL_HOME`` puts all three in one folder instead (a portable install on a USB stick,
and the tests). Project files are never kept here: they live where the crew saves them.
"""

from __future__ import annotations

import os
import pathlib
from dataclasses import dataclass

import platformdirs

APP_NAME = "FieldCal"


@dataclass(frozen=True)
class UserFolders:
    data: pathlib.Path  # crash recovery: the spool of an unsaved capture, autosaves
    config: pathlib.Path  # recent projects and other settings
    logs: pathlib.Path

    @classmethod
    def under(cls, home: pathlib.Path) -> UserFolders:
        """All three beneath one folder (``FIELDCAL_HOME`` or a given home)."""
        home = pathlib.Path(home)
        return cls(home, home, home / "logs")


def user_folders() -> UserFolders:
    """The folders for this user: ``FIELDCAL_HOME`` if set, else the platform's."""
    home = os.environ.get("FIELDCAL_HOME")
    if home:
        return UserFolders.under(pathlib.Path(home))
    return UserFolders(
        pathlib.Path(platformdirs.user_data_dir(APP_NAME, appauthor=False)),
        pathlib.Path(platformdirs.user_config_dir(APP_NAME, appauthor=False)),
        pathlib.Path(platformdirs.user_log_dir(APP_NAME, appauthor=False)),
    )
