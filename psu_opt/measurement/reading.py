"""Measurement files: reading one (:func:`read_measurements`; the header tells the kind) and
writing one (:func:`write_measurements`), in the kind's own columns (docs/interfaces.md,
"Measurements (CSV)")."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from psu_opt.config import Config
from psu_opt.exceptions import InputError, UnreachablePose
from psu_opt.io import Table, read_header, read_table, write_text_atomic
from psu_opt.mechanisms import mechanism_of, nominal_kinematics
from psu_opt.measurement.records import ANGLE_COLUMNS, STATION_COLUMN, UNCERTAINTY_COLUMNS, Measurements
from psu_opt.measurement.kind_specs import MIXED, ORIENTATIONS, TARGETS, MeasurementKind


def _kind_of_header(path, header: list[str]) -> MeasurementKind:
    if "psi_deg" in header and "target" not in header:
        return ORIENTATIONS
    if any(c in header for c in ANGLE_COLUMNS):
        missing = [c for c in ANGLE_COLUMNS if c not in header]
        if missing:
            raise InputError(f"{path}:1: a mixed file (target readings and the pose's orientation, Eq. 35) needs all "
                             f"of {', '.join(ANGLE_COLUMNS)}; {missing[0]} is missing")
        return MIXED
    return TARGETS


def read_measurements(path: str | Path, config: Config) -> Measurements:
    """Read and validate a measurement CSV (docs/interfaces.md) for ``config``; the header tells
    the kind.

    Errors name the file and line: a missing column, a NaN, an unknown target, a duplicate
    (pose, target), a pose whose actuator values differ between rows, or an unreachable commanded
    pose.
    """
    header = read_header(path)
    mech = mechanism_of(config)
    actuators, commands = mech.actuator_columns, mech.command_columns
    joints = actuators if actuators[0] in header or commands[0] not in header else commands
    if joints == actuators and commands[0] in header:
        raise InputError(f"{path}:1: give either {actuators[0]}..{actuators[-1]} or {commands[0]}..{commands[-1]}, "
                         "not both")
    kind = _kind_of_header(path, header)
    if kind.name not in mech.measurement_kinds:
        raise InputError(f"{path}:1: {kind.name} data are not taken for the {mech.title} (it takes "
                         f"{', '.join(mech.measurement_kinds)})" + (f": {mech.measurement_reason}" if mech.measurement_reason else ""))
    own = [c for c in UNCERTAINTY_COLUMNS if c in header]
    if own and kind is not ORIENTATIONS:
        missing = [c for c in UNCERTAINTY_COLUMNS if c not in header]
        if missing:
            raise InputError(f"{path}:1: per-reading uncertainties need all of {', '.join(UNCERTAINTY_COLUMNS)}; "
                             f"{missing[0]} is missing")
    extra = UNCERTAINTY_COLUMNS if own and kind is not ORIENTATIONS else ()
    station = ()
    if STATION_COLUMN in header:
        if kind is not TARGETS:
            raise InputError(f"{path}:1: a '{STATION_COLUMN}' column is taken for target readings only: {kind.name} "
                             "data from several tracker stations are not supported (an orientation does not see the "
                             "registration it was measured through); give one station's data without the column")
        station = (STATION_COLUMN,)
    table = read_table(path, numeric=joints + kind.numeric_columns + extra,
                       text=kind.text_columns + tuple(c for c in kind.optional_text_columns if c in header) + station)
    return _group(table, config, kind, joints)



def _group(table: Table, config: Config, kind: MeasurementKind, joints: tuple[str, ...]) -> Measurements:
    # With a station column, a pose is a (pose, station) pair: each station's readings of a pose
    # are referred to the base through that station's registration.
    station = table.columns.get(STATION_COLUMN)
    keys = None if station is None else list(zip(table.columns["pose"], station))
    pose_col = table.columns["pose"] if keys is None else keys
    q = table.matrix(joints)
    order: dict = {}
    first: list[int] = []
    for k, pid in enumerate(pose_col):
        pid_text = pid if keys is None else pid[0]
        if pid not in order:
            order[pid] = len(order)
            first.append(k)
        elif not np.array_equal(q[k], q[first[order[pid]]]):
            j = first[order[pid]]
            raise InputError(f"{table.where(k)}: pose {pid_text} has {', '.join(joints)} = "
                             f"{', '.join(f'{v:g}' for v in q[k])}, but line {int(table.lines[j])} gave "
                             f"{', '.join(f'{v:g}' for v in q[j])}; one pose is one actuator setting")
        elif kind.one_row_per_pose:
            raise InputError(f"{table.where(k)}: pose {pid} appears twice (line {int(table.lines[first[order[pid]]])}); "
                             "orientation-only data have one row per pose")
    first_rows = np.array(first)
    pose_q = q[first_rows]
    pose_ids = tuple(order) if keys is None else tuple(key[0] for key in order)
    lines = table.lines[first_rows]
    commanded = None
    mech = mechanism_of(config)
    if joints == mech.command_columns:
        commanded = pose_q
        kin = nominal_kinematics(config)
        labels = [f"{table.source}:{int(ln)} (pose {p})" for ln, p in zip(lines, pose_ids)]
        try:
            d = kin.inverse_poses(mech.poses_from_output(commanded), labels)
        except UnreachablePose as exc:  # a row commands a pose no slider setting reaches: the file is wrong
            raise InputError(str(exc)) from None
    else:
        d = pose_q
    base = dict(source=table.source, pose_ids=pose_ids, pose_lines=lines, d_mm=d, commanded_deg=commanded,
                actuator_columns=mech.actuator_columns)
    if keys is None:
        return kind.from_table(table, config, base, order, first)
    names = tuple(dict.fromkeys(station))
    meas = kind.from_table(table, config, base, order, first, keys=keys)
    return dataclasses.replace(meas, stations=names, pose_station=np.array([names.index(key[1]) for key in order]))


def measurements_text(meas: Measurements, target_names: tuple[str, ...]) -> str:
    """The CSV text of ``meas`` (actuator columns; commanded angles are not repeated)."""
    return meas.kind_spec.text(meas, target_names)


def write_measurements(path: str | Path, meas: Measurements, target_names: tuple[str, ...]) -> None:
    write_text_atomic(path, measurements_text(meas, target_names))
