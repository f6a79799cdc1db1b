"""Several data files, or several tracker stations in one (docs/interfaces.md, "Several tracker
stations"): one record of their target readings (:func:`combine_stations`), and the refusal of
the same readings twice (one file under two names, a file whose readings are all another's, a
station whose readings are all another station's)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from psu_opt.config import Config
from psu_opt.exceptions import InputError
from psu_opt.measurement.records import UNCERTAINTY_COLUMNS, Measurements, PointMeasurements
from psu_opt.measurement.kind_specs import TARGETS
from psu_opt.measurement.reading import read_measurements


def read_station_files(paths, config: Config) -> Measurements:
    """The measurements of one or several files (``calibrate CONFIG DATA [DATA ...]``): one file as
    :func:`read_measurements` reads it; several, one record of their target readings, each file's
    poses read from its own stations (its ``station`` column, or one station named after the
    file's stem). The same readings twice (one file under two names, a file whose readings are
    all another's, a station whose readings are all another station's) are refused, naming both."""
    paths = [paths] if isinstance(paths, (str, Path)) else list(paths)
    _refuse_same_file(paths)
    records = [read_measurements(p, config) for p in paths]
    _refuse_same_readings(records)
    return records[0] if len(records) == 1 else combine_stations(records)


# ---- the same readings twice ----------------------------------------------------------------------

_TWICE = "those readings would count twice in one fit (every sigma too small by up to sqrt 2)"


def _refuse_same_file(paths) -> None:
    """Refuse two of ``paths`` that name one file: the same path twice, or another name (a
    symbolic or hard link) of it."""
    seen: dict[tuple[int, int], object] = {}
    for p in paths:
        try:
            st = os.stat(p)
        except (OSError, ValueError):
            continue  # read_measurements says what is wrong with it
        first = seen.get((st.st_dev, st.st_ino))
        if first is not None:
            how = "given twice" if str(first) == str(p) else "another path to it"
            raise InputError(f"{p}: the same file as {first} ({how}): {_TWICE}; give each data file once")
        seen[(st.st_dev, st.st_ino)] = p


def _refuse_same_readings(records) -> None:
    """Refuse a file whose readings are all another file's too (the same file again under another
    name or with another layout; a file with a station column given twice), and, within a file, a
    station whose readings are all another station's. Files that share some readings, and a pose
    measured twice, are kept."""
    keys = [m.kind_spec.reading_keys(m) for m in records]
    pair = _contained([set(k) for k in keys])
    if pair is not None:
        (a, b), same = pair
        na, nb = len(set(keys[a])), len(set(keys[b]))
        what = (f"the same {nb} readings as {records[a].source}" if same else
                f"each of its {nb} readings is also one of the {na} of {records[a].source}")
        raise InputError(f"{records[b].source}: {what}: {_TWICE}; give each reading once")
    for meas, k in zip(records, keys):
        if meas.kind_spec is not TARGETS or meas.pose_station is None or len(meas.stations) < 2:
            continue
        of = np.asarray(meas.pose_station)[meas.reading_pose].tolist()
        pair = _contained([{key for key, s in zip(k, of) if s == n} for n in range(len(meas.stations))])
        if pair is not None:
            (a, b), _ = pair
            raise InputError(f"{meas.source}: station {meas.stations[b]}'s readings are all station "
                             f"{meas.stations[a]}'s too: {_TWICE}; give each reading once")


def _contained(sets: list[set]) -> tuple[tuple[int, int], bool] | None:
    """The first pair (a, b) of non-empty ``sets`` with b within a (b after a where they are
    equal), and whether they are equal; None where there is none."""
    for j in range(len(sets)):
        for i in range(j):
            a, b = (i, j) if len(sets[j]) <= len(sets[i]) else (j, i)
            if sets[b] and sets[b] <= sets[a]:
                return (a, b), sets[a] == sets[b]
    return None


def combine_stations(records) -> PointMeasurements:
    """One record of several files' target readings: a file without a ``station`` column is one
    station named after its stem; lines are offset so that each maps back to its file."""
    parts, names, stations, fields = [], [], [], []
    offset = 0
    for meas in records:
        if meas.kind_spec is not TARGETS:
            raise InputError(f"{meas.source}:1: several data files are taken for target readings only ({meas.kind} "
                             "data from several tracker stations are not supported); give one file")
        own = meas.stations if meas.pose_station is not None else (Path(meas.source).stem,)
        if meas.pose_station is None and own[0] in names:
            raise InputError(f"{meas.source}: its station is named after the file's stem, {own[0]}, which another "
                             "data file already names; give the files a station column or distinct names")
        index = np.array([names.index(n) if n in names else names.append(n) or len(names) - 1 for n in own])
        per_pose = np.zeros(meas.n_poses, dtype=int) if meas.pose_station is None else np.asarray(meas.pose_station)
        stations.append(index[per_pose])
        parts.append((meas.source, offset))
        fields.append((meas, offset))
        offset += int(max(np.max(meas.reading_lines), np.max(meas.pose_lines))) + 1
    first = records[0]
    cols = {tuple(m.actuator_columns) for m in records}
    P0 = np.cumsum([0] + [m.n_poses for m in records])
    u = [m.u_mm for m in records]
    if any(x is None for x in u) and not all(x is None for x in u):
        raise InputError(f"{next(m.source for m in records if m.u_mm is None)}:1: no {', '.join(UNCERTAINTY_COLUMNS)} "
                         "columns, which other data files have; give them to every file or to none")
    assert len(cols) == 1
    commanded = [m.commanded_deg for m in records]
    return PointMeasurements(
        source=", ".join(m.source for m in records), pose_ids=sum((tuple(m.pose_ids) for m in records), ()),
        pose_lines=np.concatenate([m.pose_lines + off for m, off in fields]),
        d_mm=np.concatenate([m.d_mm for m in records]),
        commanded_deg=None if any(c is None for c in commanded) else np.concatenate(commanded),
        actuator_columns=first.actuator_columns,
        reading_pose=np.concatenate([m.reading_pose + P0[k] for k, m in enumerate(records)]),
        reading_target=np.concatenate([m.reading_target for m in records]),
        xyz_mm=np.concatenate([m.xyz_mm for m in records]),
        reading_lines=np.concatenate([m.reading_lines + off for m, off in fields]),
        u_mm=None if u[0] is None else np.concatenate(u),
        stations=tuple(names), pose_station=np.concatenate(stations), parts=tuple(parts))
