"""Laser-tracker measurements: the tracker's measurement model (:mod:`.tracker`, Eq. 29-30) and
the kinds of data it gives, each one object that reads, writes, whitens, reports and simulates its
own (:mod:`.kind_specs`), over the records of those data (:mod:`.records`); the covariances and
whitening (:mod:`.whitening`), files (:mod:`.reading`, several stations :mod:`.stations`) and
simulation (:mod:`.simulation`). :mod:`.kinds` keeps the names first imported from it."""

from psu_opt.measurement.kind_specs import (KIND_NAMES, KINDS, MIXED, ORIENTATIONS, TARGETS, MeasurementKind,
                                            MixedReadings, OrientationReadings, TargetReadings)
from psu_opt.measurement.reading import measurements_text, read_measurements, write_measurements
from psu_opt.measurement.records import (ANGLE_COLUMNS, POINT_COLUMNS, STATION_COLUMN, UNCERTAINTY_COLUMNS, Measurements,
                                         MixedMeasurements, OrientationMeasurements, PointMeasurements, PoseData,
                                         ReadingBlocks, ValidationResiduals)
from psu_opt.measurement.simulation import simulate
from psu_opt.measurement.stations import combine_stations, read_station_files
from psu_opt.measurement.whitening import draw_noise, reading_covariances, whiten_np
from psu_opt.measurement.tracker import (MeasurementModel, fit_rotation_np, measurement_model, orientation_noise_cov,
                                         orientation_covariances, orientation_std_rad)

__all__ = [
    "ANGLE_COLUMNS", "KIND_NAMES", "KINDS", "MIXED", "ORIENTATIONS",
    "POINT_COLUMNS", "TARGETS", "MeasurementKind", "Measurements", "MixedMeasurements", "MixedReadings",
    "OrientationMeasurements", "OrientationReadings", "PointMeasurements", "PoseData", "ReadingBlocks",
    "TargetReadings", "UNCERTAINTY_COLUMNS", "ValidationResiduals", "draw_noise", "measurements_text",
    "reading_covariances", "read_measurements", "simulate",
    "whiten_np", "write_measurements", "MeasurementModel", "fit_rotation_np", "measurement_model", "orientation_noise_cov",
    "orientation_std_rad", "orientation_covariances", "STATION_COLUMN", "combine_stations", "read_station_files",
]
