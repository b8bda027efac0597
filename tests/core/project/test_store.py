"""Saving and opening: round trips, backups, every kind of bad file, and saves that fail."""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import zipfile

import h5py
import numpy as np
import pytest

from core.project import chunks, model, records, schema, store
from core.project.codecs import PACK_ATTR, WriteOptions
from core.project.errors import (
    CorruptProjectError,
    NewerSchemaError,
    NotAProjectError,
    ProjectNotFoundError,
    ProjectSaveError,
    ReadOnlyProjectError,
)
from core.project.rawevents import InFile
from core.project.spool import EventSpool
from tests.core.project.fixtures import (
    assert_same,
    assert_same_state,
    build_project,
    edit_tag,
    raw_block,
    tag_of,
    text,
)


@pytest.fixture
def saved(tmp_path):
    """A project of 3 points × 2 postures saved to project.fieldcal, then closed."""
    project = build_project(np.random.default_rng(7), points=3, postures=2)
    path = tmp_path / "project.fieldcal"
    with store.create_project(path, project):
        pass
    return path, project


# ---------------------------------------------------------------------------- round trips
def test_a_saved_project_reads_back_identical(saved):
    path, project = saved
    loaded = store.read_project_file(path, deep=True)
    assert loaded.problems == ()
    assert_same_state(project.snapshot(), loaded.state)
    assert loaded.header.schema_version == schema.SCHEMA_VERSION
    assert loaded.header.format == "FieldCal project"
    assert loaded.header.file_role == "project"
    assert loaded.header.created_utc == project.state.created_utc


def test_the_file_follows_the_documented_layout(saved):
    path, project = saved
    state = project.snapshot()
    with h5py.File(path, "r", locking=False) as f:
        assert text(f.attrs["format"]) == "FieldCal project"
        assert f.attrs["schema_version"] == schema.SCHEMA_VERSION
        assert text(f.attrs["project_name"]) == "Hall 3 — Kalibrierung"
        assert text(f.attrs["site"]) == "Werft Süd, Dock 2"
        assert text(f.attrs["program"]) == "FieldCal"
        for name in ("transmitters", "arrays", "points", "control_points", "dockings", "networks"):
            assert tag_of(f[name])["container"] == "dict"
        assert [text(v) for v in f["instruments/serial"][()]] == ["TX-0042", "1234567"]
        point = next(iter(state.points.values()))
        posture = point.postures[0]
        events = f[f"points/{point.id}/postures/0/events"]
        assert events == f[f"events/{posture.events.block_id}"]  # one dataset, two links
        assert events.dtype.names == tuple(posture.events.load().events.dtype.names)
        assert events.compression == "gzip"
        assert events.shuffle
        assert events.fletcher32
        assert events.chunks is not None
        assert tag_of(f["log"])["container"] == "table"
        assert f["log/action"].shape == (len(state.log),)
        assert f["catalog/postures/posture_id"].shape == (6 + 4,)  # 4 calibration postures
        tx = f[f"transmitters/{next(iter(state.transmitters))}"]
        assert tag_of(tx)["fields"]["source"] == "factory file"
        # A posture is one group: its results are described in its tag, their arrays packed
        # in one attribute; only the raw events are an object of their own.
        posture = f[f"points/{point.id}/postures/0"]
        assert list(posture) == ["events"]
        resection = tag_of(posture)["inline"]["resection"]
        assert resection["type"] == "fieldcal.ResectionResult"
        assert resection["fields"]["method"] == "so3"
        assert posture.attrs[PACK_ATTR]["resection/covariance"].shape == (6, 6)
        assert tx.attrs[PACK_ATTR]["uncertainty/covariance"].shape == (4, 4)


def test_site_metadata_with_a_nul_or_the_escape_marker_survives_a_save(tmp_path):
    """HDF5 pads fixed-length strings with NUL, so the metadata attributes are escaped like
    every other text (hypothesis found notes of one NUL refusing to save)."""
    project = build_project(np.random.default_rng(8), points=1, postures=1)
    path = tmp_path / "nul.fieldcal"
    document = store.create_project(path, project)
    project.set_metadata(notes="a\x00b\x00", site="\ue000Hall\x00")
    document.save()
    document.close()
    loaded = store.read_project_file(path)
    assert loaded.problems == ()
    assert loaded.state.metadata.notes == "a\x00b\x00"
    assert loaded.state.metadata.site == "\ue000Hall\x00"


def test_saving_again_keeps_the_previous_version_as_backup(saved):
    path, _ = saved
    document = store.open_project(path)
    before = store.read_project_file(path).state
    document.project.set_metadata(notes="second day")
    report = document.save()
    assert report.backup == store.backup_path(path)
    assert store.read_project_file(report.backup).state.metadata.notes == before.metadata.notes
    assert store.read_project_file(path).state.metadata.notes == "second day"
    assert not document.project.dirty
    document.close()


def test_unchanged_raw_events_are_copied_between_saves_not_re_encoded(saved, monkeypatch):
    path, _ = saved
    document = store.open_project(path)
    streamed = []
    original = model.RawEvents.chunks

    def spy(self, size=32768):
        streamed.append(self.block_id)
        return original(self, size)

    monkeypatch.setattr(model.RawEvents, "chunks", spy)
    document.project.add_point("N99")
    report = document.save(verify="full")
    assert streamed == []  # every block came over by H5Ocopy
    assert len(report.blocks) == 6 + 4
    assert store.read_project_file(path, deep=True).problems == ()
    document.close()


def test_spooled_events_move_into_the_file_and_handles_follow(tmp_path):
    spool = EventSpool.create(tmp_path / "session.spool")
    project = build_project(np.random.default_rng(8), points=1, postures=2, spool=spool)
    path = tmp_path / "p.fieldcal"
    before = {b: r.load().events.copy() for b, r in project.state.raw_event_blocks().items()}
    document = store.create_project(path, project)
    spool.close()
    os.remove(tmp_path / "session.spool")  # the spool may go once saved
    for block_id, raw in project.state.raw_event_blocks().items():
        assert isinstance(raw.location, InFile)
        assert raw.location.path == str(path.resolve())
        assert raw.load().events.tobytes() == before[block_id].tobytes()
    document.project.add_point("N2")
    document.save(verify="full")
    document.close()


def test_save_as_moves_the_lock_and_a_new_file_needs_no_backup(saved, tmp_path):
    path, _ = saved
    document = store.open_project(path)
    other = tmp_path / "copy.fieldcal"
    report = document.save_as(other)
    assert report.backup is None
    assert document.path == other.absolute()
    assert not (tmp_path / "project.fieldcal.lock").exists()
    assert (tmp_path / "copy.fieldcal.lock").exists()
    document.close()
    assert not (tmp_path / "copy.fieldcal.lock").exists()


def test_creating_over_an_existing_file_is_refused(saved):
    path, project = saved
    with pytest.raises(ProjectSaveError, match="already exists"):
        store.create_project(path, project)


# ---------------------------------------------------------------------------- bad files
def test_a_missing_file(tmp_path):
    with pytest.raises(ProjectNotFoundError, match=r"There is no file nope\.fieldcal"):
        store.open_project(tmp_path / "nope.fieldcal")


@pytest.mark.parametrize(
    ("content", "expected"),
    [
        (b"Point,X,Y,Z\r\nCP1,1.0,2.0,3.0\r\n", "text file .*Point,X,Y,Z"),
        (b"\xef\xbb\xbfname;x;y\n", "text file .*name;x;y"),
        (bytes(range(256)) * 4, "not an HDF5 file"),
        (b"%PDF-1.7 ...", "PDF"),
    ],
)
def test_files_of_other_formats(tmp_path, content, expected):
    path = tmp_path / "x.fieldcal"
    path.write_bytes(content)
    with pytest.raises(NotAProjectError, match=expected) as info:
        store.open_project(path)
    assert info.value.hint


def test_a_zip_archive_and_a_folder(tmp_path, saved):
    archive = tmp_path / "x.fieldcal"
    with zipfile.ZipFile(archive, "w") as z:
        z.write(saved[0], "project.fieldcal")
    with pytest.raises(NotAProjectError, match="ZIP archive"):
        store.open_project(archive)
    with pytest.raises(NotAProjectError, match="folder"):
        store.read_project_file(tmp_path)


def test_an_hdf5_file_of_another_program(tmp_path):
    path = tmp_path / "other.h5"
    with h5py.File(path, "w") as f:
        f.attrs["program"] = "SomeLogger"
        f["data"] = np.arange(3)
    with pytest.raises(NotAProjectError, match="HDF5 file, written by SomeLogger, but not a"):
        store.open_project(path)


def test_an_empty_file(tmp_path):
    path = tmp_path / "empty.fieldcal"
    path.write_bytes(b"")
    with pytest.raises(CorruptProjectError, match="empty"):
        store.open_project(path)


@pytest.mark.parametrize("fraction", [0.0005, 0.01, 0.3, 0.6, 0.95, 0.9999])
def test_truncated_files(saved, tmp_path, fraction):
    path, _ = saved
    data = path.read_bytes()
    cut = tmp_path / "cut.fieldcal"
    cut.write_bytes(data[: max(8, int(len(data) * fraction))])
    with pytest.raises((CorruptProjectError, NotAProjectError)) as info:
        store.open_project(cut, read_only=True)
    if fraction > 0.01:
        assert "truncated" in str(info.value)
        assert f"should have {len(data)}" in str(info.value)


def test_truncated_file_hint_points_to_the_backup(saved):
    path, _ = saved
    document = store.open_project(path)
    document.project.add_point("N50")
    document.save()
    document.close()
    path.write_bytes(path.read_bytes()[:-1000])
    with pytest.raises(CorruptProjectError) as info:
        store.open_project(path)
    assert "project.fieldcal.bak" in info.value.hint
    assert store.read_project_file(store.backup_path(path)).problems == ()


def test_damage_in_several_places_is_reported_all_at_once(saved):
    path, project = saved
    state = project.snapshot()
    points = list(state.points.values())
    with h5py.File(path, "r+", locking=False) as f:
        # 1: a field of one posture's resection is gone
        posture = f[f"points/{points[0].id}/postures/1"]
        edit_tag(posture, lambda t: t["inline"]["resection"]["packed"].remove("covariance"))
        # 2: an impossible value in the transmitter (validated by Transmitter itself)
        tx = f[f"transmitters/{next(iter(state.transmitters))}"]
        edit_tag(tx, lambda t: t["inline"]["transmitter"]["fields"].update(rotation_sign=3))
        # 3: a posture naming an array that does not exist
        posture = f[f"points/{points[2].id}/postures/0"]
        edit_tag(posture, lambda t: t["fields"].update(array_id="array-0099"))
    with pytest.raises(CorruptProjectError) as info:
        store.open_project(path)
    messages = [str(p) for p in info.value.problems]
    assert len(messages) >= 3, messages
    assert any("covariance" in m and "missing" in m for m in messages)
    assert any("rotation_sign" in m for m in messages)
    assert any("array-0099" in m for m in messages)
    # The readable rest can still be opened read-only to salvage it.
    salvage = store.open_project(path, read_only=True, allow_problems=True)
    assert salvage.read_only
    assert len(salvage.problems) >= 3
    assert points[1].id in salvage.project.state.points


def test_damaged_raw_events_are_found_by_a_deep_check(saved):
    path, project = saved
    raw = next(iter(project.state.raw_event_blocks().values()))
    with h5py.File(path, "r", locking=False) as f:
        offset = (
            f[f"events/{raw.block_id}"].id.get_offset()
            or f[f"events/{raw.block_id}"].id.get_chunk_info(0).byte_offset
        )
    data = bytearray(path.read_bytes())
    data[offset + 100] ^= 0xFF
    path.write_bytes(bytes(data))
    assert store.read_project_file(path).errors == ()  # the quick open does not read events
    deep = store.read_project_file(path, deep=True)
    assert [p.location for p in deep.errors] == [f"/events/{raw.block_id}"]
    with pytest.raises(CorruptProjectError, match="cannot be read"):
        store.open_project(path, read_only=True).project.state.raw_event_blocks()[
            raw.block_id
        ].load()


def test_random_byte_damage_never_escapes_as_an_unexpected_error(saved, tmp_path):
    """Whatever bytes are flipped, opening either works or raises a FieldCalError."""
    path, _ = saved
    data = path.read_bytes()
    rng = np.random.default_rng(11)
    outcomes = {"opened": 0, "refused": 0}
    for trial in range(60):
        damaged = bytearray(data)
        for position in rng.integers(0, len(data), size=rng.integers(1, 20)):
            damaged[position] = rng.integers(0, 256)
        bad = tmp_path / f"bad{trial}.fieldcal"
        bad.write_bytes(bytes(damaged))
        try:
            document = store.open_project(bad, read_only=True)
        except (CorruptProjectError, NotAProjectError, NewerSchemaError):
            outcomes["refused"] += 1
            continue
        outcomes["opened"] += 1
        for raw in document.project.state.raw_event_blocks().values():
            with contextlib.suppress(CorruptProjectError):
                raw.load()
    assert outcomes["refused"] > 0


# ---------------------------------------------------------------------------- versions
def _set_root(path, **attrs):
    with h5py.File(path, "r+", locking=False) as f:
        for key, value in attrs.items():
            f.attrs[key] = value


def test_a_newer_readable_file_opens_read_only_and_is_never_written(saved, tmp_path):
    path, project = saved
    _set_root(path, schema_version=np.int64(schema.SCHEMA_VERSION + 1))
    with h5py.File(path, "r+", locking=False) as f:
        f.create_group("future_feature").attrs["x"] = 1  # something this version ignores
    before = path.read_bytes()
    document = store.open_project(path)
    assert document.read_only
    assert any("newer format" in n for n in document.notices)
    assert document.lock is None
    assert_same(project.state.points, document.project.state.points)
    with pytest.raises(NewerSchemaError, match="saving it would lose"):
        document.save()
    with pytest.raises(NewerSchemaError):
        document.save_as(tmp_path / "copy.fieldcal")
    assert path.read_bytes() == before
    assert not (tmp_path / "copy.fieldcal").exists()


def test_a_newer_unreadable_file_is_refused_with_the_version_needed(saved):
    path, _ = saved
    _set_root(
        path,
        schema_version=np.int64(schema.SCHEMA_VERSION + 3),
        readable_by_schema=np.int64(schema.SCHEMA_VERSION + 2),
        program_version="9.1",
    )
    with pytest.raises(NewerSchemaError, match=r"FieldCal 9\.1") as info:
        store.open_project(path, read_only=True)
    assert info.value.file_version == schema.SCHEMA_VERSION + 3
    assert "newer FieldCal" in info.value.hint


def test_a_damaged_header_is_reported(saved):
    path, _ = saved
    with h5py.File(path, "r+", locking=False) as f:
        del f.attrs["project_id"]
    with pytest.raises(CorruptProjectError, match="header"):
        store.open_project(path)


# ---------------------------------------------------------------------------- failing saves
def test_a_full_disk_leaves_the_old_file_and_no_temporary(saved, monkeypatch):
    path, _ = saved
    document = store.open_project(path)
    document.project.add_point("N7")
    before = path.read_bytes()

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(schema, "write_state", full)
    with pytest.raises(ProjectSaveError, match="disk is full") as info:
        document.save()
    assert "Free some space" in info.value.hint
    assert path.read_bytes() == before
    assert [p.name for p in path.parent.iterdir() if p.suffix == ".tmp"] == []
    assert document.project.dirty
    document.close()


def test_a_copy_that_does_not_read_back_is_never_put_in_place(saved, monkeypatch):
    path, _ = saved
    document = store.open_project(path)
    document.project.add_point("N8")
    before = path.read_bytes()
    real = schema.read_state

    def lossy(reader, header):
        state = real(reader, header)
        points = dict(state.points)
        points.popitem()
        return records.ProjectState(
            state.project_id,
            state.created_utc,
            state.metadata,
            state.transmitters,
            state.arrays,
            points,
            log=state.log,
            revision=state.revision,
        )

    monkeypatch.setattr(schema, "read_state", lossy)
    with pytest.raises(ProjectSaveError, match="did not read back correctly"):
        document.save()
    assert path.read_bytes() == before
    assert not store.backup_path(path).exists()
    document.close()


def test_read_only_documents_refuse_to_save_but_may_save_a_copy(saved, tmp_path):
    path, _ = saved
    document = store.open_project(path, read_only=True)
    with pytest.raises(ReadOnlyProjectError, match="open read-only"):
        document.save()
    document.save_as(tmp_path / "copy.fieldcal")
    assert not document.read_only
    document.close()


def test_a_lost_lock_stops_the_save(saved):
    path, _ = saved
    document = store.open_project(path)
    os.remove(document.lock.path)
    with pytest.raises(ProjectSaveError, match=r"lock .* was lost"):
        document.save()


def test_leftover_temporaries_of_dead_processes_are_removed(saved):
    path, _ = saved
    leftover = store.temporary_name(path)
    shutil.copy(path, leftover)
    name = leftover.name.split("~")
    dead = leftover.with_name("~".join([name[0], "999999", *name[2:]]))
    leftover.rename(dead)
    mine = store.temporary_name(path)  # this process is alive: must be left alone
    mine.write_bytes(b"in progress")
    removed = store.remove_stale_temporaries(path)
    assert removed == [dead]
    assert mine.exists()


def test_a_folder_that_does_not_exist(tmp_path):
    project = build_project(np.random.default_rng(1), points=1, postures=1)
    with pytest.raises(ProjectSaveError, match="does not exist"):
        store.write_project_file(project.snapshot(), tmp_path / "no" / "p.fieldcal")


def test_a_changed_digit_in_a_stored_number_is_caught_by_a_checksum(saved):
    """Scalars live in fixed-length tags inside checksummed object headers: a bit flip in a
    stored number must not pass silently as a slightly different number."""
    path, _ = saved
    data = bytearray(path.read_bytes())
    marker = b'"variance_factor":'
    at = data.find(marker)
    assert at > 0
    digit = at + len(marker) + 2
    assert chr(data[digit]).isdigit()
    data[digit] = ord("7") if data[digit] != ord("7") else ord("3")
    path.write_bytes(bytes(data))
    with pytest.raises(CorruptProjectError) as info:
        store.open_project(path)
    assert any("checksum" in p.message for p in info.value.problems)


def test_control_points_are_imported_with_the_file_s_name_and_hash(tmp_path):
    import hashlib
    import pathlib

    example = pathlib.Path(__file__).resolve().parents[3] / "resources/examples/control_points.csv"
    project = build_project(np.random.default_rng(3), points=0)
    record = project.import_control_points(example)
    assert record.source_file == "control_points.csv"
    assert record.source_sha256 == hashlib.sha256(example.read_bytes()).hexdigest()
    assert record.points.report is not None
    path = tmp_path / "cp.fieldcal"
    store.create_project(path, project).close()
    back = store.read_project_file(path).state.control_points[record.id]
    assert_same(record, back)
    assert project.state.log[-1].action == "import control points"


def test_a_project_on_a_read_only_medium_opens_read_only_with_a_word_why(saved, monkeypatch):
    path, _ = saved
    real = os.open

    def refuse_lock(name, flags, *args):
        if str(name).endswith(".lock") and flags & os.O_CREAT:
            raise PermissionError(errno.EROFS, "Read-only file system")
        return real(name, flags, *args)

    monkeypatch.setattr(os, "open", refuse_lock)
    document = store.open_project(path)
    assert document.read_only
    assert "cannot be written to" in document.read_only_reason
    assert any("Save As" in n for n in document.notices)
    with pytest.raises(ReadOnlyProjectError):
        document.save()


# ---------------------------------------------------------------------------- raw events
def _spooled_project(tmp_path, seed=9):
    spool = EventSpool.create(tmp_path / f"s{seed}.spool")
    return build_project(np.random.default_rng(seed), points=1, postures=2, spool=spool), spool


def test_new_events_are_checked_as_stored_before_the_file_is_replaced(saved, monkeypatch):
    """A chunk that reads back other than it was written (a failing disk, as the file
    system gives it back) stops the save: verify="new" compares the stored bytes."""
    path, _ = saved
    document = store.open_project(path)
    document.project.add_posture(
        next(iter(document.project.state.points)),
        transmitter_id=next(iter(document.project.state.transmitters)),
        array_id=next(iter(document.project.state.arrays)),
        events=raw_block(np.random.default_rng(3), revolutions=400),
    )
    before = path.read_bytes()
    real = chunks.ChunkFilters.encode

    def written_wrong(self, rows):
        good = real(self, rows)
        damaged = bytearray(good.data)
        damaged[len(damaged) // 2] ^= 0x01
        return chunks.EncodedChunk(bytes(damaged), good.crc, good.source_crc)

    monkeypatch.setattr(chunks.ChunkFilters, "encode", written_wrong)
    with pytest.raises(ProjectSaveError, match="raw events read back differ"):
        document.save()
    assert path.read_bytes() == before
    assert [p.name for p in path.parent.iterdir() if p.suffix == ".tmp"] == []
    document.close()


def test_full_verification_also_decodes_new_events_through_hdf5(tmp_path, monkeypatch):
    project, spool = _spooled_project(tmp_path)
    real = chunks.ChunkFilters.encode

    def misreported(self, rows):  # stored bytes fine, but not those of these rows
        good = real(self, rows)
        return chunks.EncodedChunk(good.data, good.crc, good.source_crc ^ 1)

    monkeypatch.setattr(chunks.ChunkFilters, "encode", misreported)
    store.write_project_file(project.snapshot(), tmp_path / "new.fieldcal", verify="new")
    with pytest.raises(ProjectSaveError, match="raw events read back differ"):
        store.write_project_file(project.snapshot(), tmp_path / "full.fieldcal", verify="full")
    assert not (tmp_path / "full.fieldcal").exists()
    spool.close()


def test_a_compression_fault_in_memory_fails_the_save_cleanly(saved, monkeypatch):
    path, _ = saved
    project, spool = _spooled_project(path.parent)
    monkeypatch.setattr(chunks, "inflate", lambda data: b"not the data")
    target = path.parent / "other.fieldcal"
    with pytest.raises(ProjectSaveError, match="did not check out") as info:
        store.write_project_file(project.snapshot(), target)
    assert "unchanged" in info.value.message
    assert not target.exists()
    assert [p.name for p in path.parent.iterdir() if p.suffix == ".tmp"] == []
    spool.close()


@pytest.mark.parametrize(
    "options",
    [
        WriteOptions(compression="lzf"),  # filtered by HDF5 itself: no Python lzf
        WriteOptions(compression=None, shuffle=False),
        WriteOptions(compression_level=6, event_chunk=1000),
    ],
    ids=["lzf", "uncompressed", "gzip-6, small chunks"],
)
@pytest.mark.parametrize("verify", ["new", "full"])
def test_every_storage_choice_saves_and_reads_back_exactly(tmp_path, options, verify):
    project, spool = _spooled_project(tmp_path)
    before = {b: r.load().events.tobytes() for b, r in project.state.raw_event_blocks().items()}
    path = tmp_path / "p.fieldcal"
    document = store.create_project(path, project, options=options, verify=verify)
    spool.close()
    loaded = store.read_project_file(path, deep=True)
    assert loaded.problems == ()
    for block_id, raw in loaded.state.raw_event_blocks().items():
        assert raw.load().events.tobytes() == before[block_id]
    with h5py.File(path, "r", locking=False) as f:
        dataset = f[f"events/{next(iter(before))}"]
        assert dataset.fletcher32
        assert dataset.compression == options.compression
    document.close()


def test_a_file_readable_only_by_a_newer_format_names_that_format_not_its_own(saved):
    """Issue 21 finding 7: readable_by_schema = 3 said "format 2 cannot read format 2"."""
    path, _ = saved
    _set_root(
        path,
        schema_version=np.int64(schema.SCHEMA_VERSION),
        readable_by_schema=np.int64(schema.SCHEMA_VERSION + 1),
    )
    with pytest.raises(NewerSchemaError) as info:
        store.open_project(path, read_only=True)
    message = info.value.message
    assert f"read format {schema.SCHEMA_VERSION + 1} or newer" in message
    assert f"reads format {schema.SCHEMA_VERSION}." in message
