; Inno Setup 6.3 or later (for "x64compatible"): FieldCal for Windows, from fieldcal.spec's folder.
;
;   python installer\build.py --no-packages      (makes dist\fieldcal\)
;   iscc /DAppVersion=<version from pyproject.toml> installer\fieldcal.iss
;
; installer\build.py runs ISCC itself when Inno Setup is installed. See installer\README.md.
;
; A per-user install: no administrator rights, into %LOCALAPPDATA%\Programs\FieldCal, with a
; Start-menu entry and the .fieldcal file association in HKEY_CURRENT_USER. The uninstaller
; removes the folder, the entry and the association. The crew's projects and FieldCal's own
; folder (%APPDATA%\logs, recovery files) are theirs and stay.

#ifndef AppVersion
  #error Pass the version: iscc /DAppVersion=0.1.0 installer\fieldcal.iss (build.py does)
#endif

#define AppName "FieldCal"
#define ProgId "FieldCal.Project"
#define GuiExe "FieldCal-GUI.exe"

[Setup]
; The AppId ties upgrades and the uninstaller together: never change it.
AppId={{5B0F3C8E-7A41-4D7E-9C2B-0F1E6A3D9C21}
AppName={#AppName}
AppVersion={#AppVersion}
AppVerName={#AppName} {#AppVersion}
AppPublisher=FieldCal
VersionInfoVersion={#AppVersion}
; Per user, no UAC prompt; {autopf} is then %LOCALAPPDATA%\Programs.
PrivilegesRequired=lowest
PrivilegesRequiredOverridesAllowed=dialog
DefaultDirName={autopf}\{#AppName}
DefaultGroupName={#AppName}
DisableProgramGroupPage=yes
ChangesAssociations=yes
ArchitecturesAllowed=x64compatible
ArchitecturesInstallIn64BitMode=x64compatible
SourceDir=..
OutputDir=dist
OutputBaseFilename=fieldcal-{#AppVersion}-windows-setup
SetupIconFile=resources\icons\fieldcal.ico
UninstallDisplayIcon={app}\{#GuiExe}
Compression=lzma2
SolidCompression=yes
WizardStyle=modern

[Files]
Source: "dist\fieldcal\*"; DestDir: "{app}"; Flags: ignoreversion recursesubdirs createallsubdirs

[Icons]
Name: "{autoprograms}\{#AppName}"; Filename: "{app}\{#GuiExe}"; Comment: "Field calibration of rotary-laser transmitters"
Name: "{autoprograms}\{#AppName} demo"; Filename: "{app}\{#GuiExe}"; Parameters: "demo"; Comment: "FieldCal on a demo project with the built-in simulator"

[Registry]
; HKA is HKEY_CURRENT_USER in a per-user install. Each key goes with the uninstaller.
Root: HKA; Subkey: "Software\Classes\.fieldcal"; ValueType: string; ValueName: ""; ValueData: "{#ProgId}"; Flags: uninsdeletevalue
Root: HKA; Subkey: "Software\Classes\.fieldcal\OpenWithProgids"; ValueType: string; ValueName: "{#ProgId}"; ValueData: ""; Flags: uninsdeletevalue
Root: HKA; Subkey: "Software\Classes\{#ProgId}"; ValueType: string; ValueName: ""; ValueData: "FieldCal project"; Flags: uninsdeletekey
Root: HKA; Subkey: "Software\Classes\{#ProgId}\DefaultIcon"; ValueType: string; ValueName: ""; ValueData: "{app}\{#GuiExe},0"
Root: HKA; Subkey: "Software\Classes\{#ProgId}\shell\open\command"; ValueType: string; ValueName: ""; ValueData: """{app}\{#GuiExe}"" gui ""%1"""
Root: HKA; Subkey: "Software\Classes\Applications\{#GuiExe}\SupportedTypes"; ValueType: string; ValueName: ".fieldcal"; ValueData: ""; Flags: uninsdeletekey

[Run]
Filename: "{app}\{#GuiExe}"; Parameters: "demo"; Description: "Open the FieldCal demo now"; Flags: nowait postinstall skipifsilent

[UninstallDelete]
; Everything in the program folder is the installer's own: nothing of the crew's is there.
Type: filesandordirs; Name: "{app}"
