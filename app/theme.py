"""Look and feel for the field: large controls, high contrast, status never by colour alone.

Two themes: "sunlight" (the default — black on white, heavy borders, large type, for a
laptop screen outdoors) and "standard" (quieter greys for the office). Status colours are
always paired with a word or symbol (✔ PASS / ⚠ CHECK / ✖ FAIL) so that they survive glare,
colour blindness and black-and-white printouts.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pyqtgraph as pg
from PySide6.QtGui import QColor, QFont, QPalette
from PySide6.QtWidgets import QApplication


@dataclass(frozen=True)
class Theme:
    name: str
    window: str
    surface: str
    text: str
    muted: str
    accent: str
    accent_text: str
    border: str
    good: str
    warn: str
    bad: str
    base_point_size: int
    border_width: int

    def status_color(self, status: str) -> str:
        return {"good": self.good, "warn": self.warn, "bad": self.bad}.get(status, self.muted)


SUNLIGHT = Theme(
    name="sunlight",
    window="#ffffff",
    surface="#ffffff",
    text="#000000",
    muted="#333333",
    accent="#0033a0",
    accent_text="#ffffff",
    border="#000000",
    good="#006b1e",
    warn="#8a5a00",
    bad="#b00000",
    base_point_size=12,
    border_width=2,
)

STANDARD = Theme(
    name="standard",
    window="#f3f4f6",
    surface="#ffffff",
    text="#1f2328",
    muted="#57606a",
    accent="#1f6feb",
    accent_text="#ffffff",
    border="#8c959f",
    good="#1a7f37",
    warn="#9a6700",
    bad="#cf222e",
    base_point_size=11,
    border_width=1,
)

THEMES = {t.name: t for t in (SUNLIGHT, STANDARD)}

STATUS_SYMBOL = {"good": "✔", "warn": "⚠", "bad": "✖", "idle": "○"}


ICONS = Path(__file__).resolve().parents[1] / "resources" / "icons"


def _icon(name: str) -> str:
    return (ICONS / name).as_posix()


def stylesheet(t: Theme) -> str:
    b = t.border_width
    return f"""
    QWidget {{ color: {t.text}; background: {t.window}; }}
    QMainWindow, QDialog {{ background: {t.window}; }}
    QLabel#PageTitle {{ font-size: {t.base_point_size + 8}pt; font-weight: 700; }}
    QLabel#PageHint {{ color: {t.muted}; font-size: {t.base_point_size}pt; }}
    QLabel#BigNumber {{ font-size: {t.base_point_size + 10}pt; font-weight: 700;
                        font-family: "DejaVu Sans Mono", monospace; }}
    QLabel#Instruction {{ font-size: {t.base_point_size + 3}pt; font-weight: 600;
                          border: {b}px solid {t.border}; padding: 10px;
                          background: {t.surface}; }}
    QLabel[status="good"] {{ color: {t.good}; font-weight: 700; }}
    QLabel[status="warn"] {{ color: {t.warn}; font-weight: 700; }}
    QLabel[status="bad"] {{ color: {t.bad}; font-weight: 700; }}
    QLabel#InlineError {{ color: {t.bad}; font-weight: 600; }}
    QLabel#InlineWarning {{ color: {t.warn}; font-weight: 600; }}
    QPushButton {{ min-height: 40px; padding: 4px 16px; border: {b}px solid {t.border};
                   border-radius: 4px; background: {t.surface}; font-weight: 600; }}
    QPushButton:hover {{ background: #e8eefc; }}
    QPushButton:focus {{ outline: none; border: {b + 1}px solid {t.accent}; }}
    QPushButton:disabled {{ color: #8c8c8c; border-color: #b0b0b0; }}
    QPushButton#Primary {{ background: {t.accent}; color: {t.accent_text};
                           border-color: {t.accent}; font-size: {t.base_point_size + 2}pt; }}
    QPushButton#Primary:disabled {{ background: #b0b8c8; border-color: #b0b8c8; }}
    QPushButton#Danger {{ color: {t.bad}; border-color: {t.bad}; }}
    QLineEdit, QComboBox, QSpinBox, QDoubleSpinBox, QPlainTextEdit, QTextEdit {{
        min-height: 34px; border: {b}px solid {t.border}; border-radius: 3px;
        padding: 2px 6px; background: {t.surface}; selection-background-color: {t.accent};
        selection-color: {t.accent_text}; }}
    QLineEdit[invalid="true"] {{ border: {b + 1}px solid {t.bad}; }}
    QTableView, QTableWidget, QTreeView, QListView {{ border: {b}px solid {t.border};
        gridline-color: #9a9a9a; background: {t.surface};
        selection-background-color: {t.accent}; selection-color: {t.accent_text}; }}
    QHeaderView::section {{ background: #e6e6e6; color: {t.text}; font-weight: 700;
        border: 1px solid #9a9a9a; padding: 4px; }}
    QGroupBox {{ border: {b}px solid {t.border}; border-radius: 4px; margin-top: 16px;
        padding-top: 10px; font-weight: 700; }}
    QGroupBox::title {{ subcontrol-origin: margin; left: 10px; padding: 0 4px; }}
    QTabBar::tab {{ min-height: 34px; padding: 4px 14px; border: {b}px solid {t.border};
        border-bottom: none; background: #e6e6e6; font-weight: 600; }}
    QTabBar::tab:selected {{ background: {t.surface}; }}
    QProgressBar {{ border: {b}px solid {t.border}; min-height: 22px; text-align: center;
        font-weight: 700; }}
    QProgressBar::chunk {{ background: {t.accent}; }}
    QStatusBar {{ border-top: {b}px solid {t.border}; }}
    QToolTip {{ color: {t.text}; background: #ffffe0; border: 1px solid {t.border}; }}
    QCheckBox, QRadioButton {{ spacing: 10px; min-height: 34px; }}
    QCheckBox::indicator, QRadioButton::indicator {{ width: 24px; height: 24px;
        border: {b + 1}px solid {t.border}; background: {t.surface}; }}
    QCheckBox::indicator {{ border-radius: 3px; }}
    QCheckBox::indicator:checked {{ background: {t.accent}; border-color: {t.border};
        image: url({_icon("check.svg")}); }}
    QRadioButton::indicator {{ border-radius: {12 + b // 2}px; }}
    QRadioButton::indicator:checked {{ background: qradialgradient(cx: 0.5, cy: 0.5,
        radius: 0.5, fx: 0.5, fy: 0.5, stop: 0 {t.accent}, stop: 0.5 {t.accent},
        stop: 0.56 {t.surface}, stop: 1 {t.surface}); }}
    QCheckBox::indicator:disabled, QRadioButton::indicator:disabled {{ border-color: #8c8c8c; }}
    QAbstractSpinBox {{ padding-right: 76px; }}
    QAbstractSpinBox::up-button, QAbstractSpinBox::down-button {{ width: 34px;
        subcontrol-origin: border; border-left: {b}px solid {t.border}; background: #e6e6e6; }}
    QAbstractSpinBox::up-button {{ subcontrol-position: right; }}
    QAbstractSpinBox::down-button {{ subcontrol-position: right; right: 36px; }}
    QAbstractSpinBox::up-button:pressed, QAbstractSpinBox::down-button:pressed {{
        background: #b8c4e0; }}
    QAbstractSpinBox::up-arrow {{ image: url({_icon("step-up.svg")}); width: 16px;
        height: 16px; }}
    QAbstractSpinBox::down-arrow {{ image: url({_icon("step-down.svg")}); width: 16px;
        height: 16px; }}
    QAbstractSpinBox::up-arrow:disabled, QAbstractSpinBox::down-arrow:disabled {{
        image: none; }}
    QComboBox::drop-down {{ width: 34px; border-left: {b}px solid {t.border};
        background: #e6e6e6; }}
    QComboBox::down-arrow {{ image: url({_icon("combo-down.svg")}); width: 14px;
        height: 10px; }}
    QHeaderView:vertical {{ qproperty-defaultSectionSize: 40; }}
    QTableView QComboBox, QTableView QLineEdit, QTableView QAbstractSpinBox {{
        min-height: 0px; border-width: 1px; padding: 0px 4px; }}
    QListWidget#StepNavigator::item {{ padding: 4px; }}
    """


def apply_theme(app: QApplication, name: str = "sunlight") -> Theme:
    """Apply a theme to the whole application (widgets, palette, plots)."""
    theme = THEMES.get(name, SUNLIGHT)
    font = QFont("DejaVu Sans")
    font.setPointSize(theme.base_point_size)
    app.setFont(font)
    palette = QPalette()
    palette.setColor(QPalette.ColorRole.Window, QColor(theme.window))
    palette.setColor(QPalette.ColorRole.Base, QColor(theme.surface))
    palette.setColor(QPalette.ColorRole.Text, QColor(theme.text))
    palette.setColor(QPalette.ColorRole.WindowText, QColor(theme.text))
    palette.setColor(QPalette.ColorRole.Highlight, QColor(theme.accent))
    palette.setColor(QPalette.ColorRole.HighlightedText, QColor(theme.accent_text))
    app.setPalette(palette)
    app.setStyleSheet(stylesheet(theme))
    app.setProperty("fieldcal_theme", theme.name)
    pg.setConfigOptions(background=theme.surface, foreground=theme.text, antialias=True)
    return theme


def current_theme() -> Theme:
    app = QApplication.instance()
    name = app.property("fieldcal_theme") if app is not None else None
    return THEMES.get(name or "sunlight", SUNLIGHT)


# Plot pens that stay distinguishable in glare and for colour-blind users (Okabe–Ito).
SERIES_COLORS = (
    "#0072B2",
    "#D55E00",
    "#009E73",
    "#CC79A7",
    "#E69F00",
    "#56B4E9",
    "#000000",
    "#F0E442",
)


def series_color(index: int) -> str:
    return SERIES_COLORS[index % len(SERIES_COLORS)]
