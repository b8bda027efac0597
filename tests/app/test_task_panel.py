"""The tools' task panel: every result arrives, a cancelled or superseded one never does."""

import threading

import pytest

from app.widgets.task_panel import TaskPanel
from app.workers import Cancelled
from core.errors import InputError


@pytest.fixture
def panel(qtbot):
    p = TaskPanel()
    qtbot.addWidget(p)
    p.show()
    yield p
    p.runner.cancel_all()
    p.runner.wait(5000)


def test_instant_tasks_always_deliver(panel, qtbot):
    results = []
    for k in range(200):  # a task may finish before start() returns
        panel.start(lambda report, k=k: k, "instant", results.append, pytest.fail)
        qtbot.waitUntil(lambda: not panel.busy, timeout=5000)
    assert results == list(range(200))
    assert "done" in panel.status.text()


def test_cancel_drops_the_result_and_stops_the_work(panel, qtbot):
    release = threading.Event()
    stopped = threading.Event()

    def work(report):
        release.wait(5)
        try:
            for k in range(10000):
                report(k / 10000, "step")
        except Cancelled:
            stopped.set()
            raise
        return "late"

    results = []
    panel.start(work, "long", results.append, pytest.fail)
    assert panel.busy
    assert panel.cancel_button.isVisible()
    panel.cancel()
    release.set()
    assert not panel.busy
    assert stopped.wait(5)  # the worker stopped at its next report
    qtbot.wait(200)
    assert results == []
    assert "cancelled" in panel.status.text()
    assert panel.status.property("status") == "warn"


def test_a_newer_task_supersedes_an_older_one(panel, qtbot):
    release = threading.Event()
    results = []
    panel.start(lambda report: release.wait(5) and "old", "first", results.append, pytest.fail)
    panel.start(lambda report: "new", "second", results.append, pytest.fail)
    release.set()
    qtbot.waitUntil(lambda: results == ["new"], timeout=5000)
    qtbot.wait(200)
    assert results == ["new"]


def test_errors_reach_the_caller_and_progress_is_shown(panel, qtbot):
    errors = []
    gate = threading.Event()

    def work(report):
        report(0.5, "half way")
        gate.wait(5)
        raise InputError("Nothing to do.")

    panel.start(work, "failing", pytest.fail, errors.append)
    qtbot.waitUntil(lambda: panel.bar.value() == 500, timeout=5000)
    assert "failing: half way" in panel.status.text()
    gate.set()
    qtbot.waitUntil(lambda: bool(errors), timeout=5000)
    assert isinstance(errors[0], InputError)
    assert panel.status.property("status") == "bad"
    assert not panel.bar.isVisible()
