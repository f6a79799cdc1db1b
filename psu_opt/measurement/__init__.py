"""Laser-tracker measurements: the tracker's measurement model (:mod:`.tracker`, Eq. 29-30) and
the kinds of data it gives, each one object that reads, writes, whitens, reports and simulates its
own (:mod:`.kinds`)."""

from psu_opt.measurement.kinds import (ANGLE_COLUMNS, KIND_NAMES, KINDS, MIXED,
                                       ORIENTATIONS, POINT_COLUMNS, TARGETS, MeasurementKind, Measurements,
                                       MixedMeasurements, MixedReadings, OrientationMeasurements, OrientationReadings,
                                       PointMeasurements, PoseData, ReadingBlocks, TargetReadings, UNCERTAINTY_COLUMNS,
                                       ValidationResiduals, draw_noise, measurements_text, read_measurements,
                                       reading_covariances, simulate, whiten_np, write_measurements,
                                       STATION_COLUMN, combine_stations, read_station_files)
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
