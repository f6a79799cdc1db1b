"""The names first imported from here, where one module held the records, the whitening, the kinds,
file reading, station merging and simulation; each now lives in its own module:

- :mod:`.records`: the data records and their columns;
- :mod:`.whitening`: covariances, whitening and noise;
- :mod:`.kind_specs`: the kinds of data (:class:`MeasurementKind`, :data:`KINDS`);
- :mod:`.reading`: measurement files, read and written;
- :mod:`.stations`: several files or tracker stations in one record;
- :mod:`.simulation`: synthetic data.
"""

from psu_opt.measurement.kind_specs import (KIND_NAMES, KINDS, MIXED, ORIENTATIONS, TARGETS, MeasurementKind,
                                            MixedReadings, OrientationReadings, TargetReadings)
from psu_opt.measurement.reading import measurements_text, read_measurements, write_measurements
from psu_opt.measurement.records import (ANGLE_COLUMNS, ORIENTATION_SOURCE_COLUMN, ORIENTATION_SOURCES, POINT_COLUMNS,
                                         STATION_COLUMN, UNCERTAINTY_COLUMNS, Measurements, MixedMeasurements,
                                         OrientationMeasurements, PointMeasurements, PoseData, ReadingBlocks,
                                         ValidationResiduals)
from psu_opt.measurement.simulation import simulate
from psu_opt.measurement.stations import combine_stations, read_station_files
from psu_opt.measurement.whitening import draw_noise, reading_covariances, whiten_np

__all__ = [
    "ANGLE_COLUMNS", "KIND_NAMES", "KINDS", "MIXED", "ORIENTATIONS", "ORIENTATION_SOURCE_COLUMN", "ORIENTATION_SOURCES",
    "POINT_COLUMNS", "STATION_COLUMN", "TARGETS", "UNCERTAINTY_COLUMNS", "MeasurementKind", "Measurements",
    "MixedMeasurements", "MixedReadings", "OrientationMeasurements", "OrientationReadings", "PointMeasurements",
    "PoseData", "ReadingBlocks", "TargetReadings", "ValidationResiduals", "combine_stations", "draw_noise",
    "measurements_text", "read_measurements", "read_station_files", "reading_covariances", "simulate", "whiten_np",
    "write_measurements",
]
