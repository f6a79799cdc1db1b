"""psu_opt's files in and out, validated at the edge: every name of the package, from its modules.

- :mod:`~psu_opt.io.reading`: input files read whole and bounded (:func:`read_bytes`, :func:`read_text`).
- :mod:`~psu_opt.io.yaml_files`: the hardened YAML loader and its dumper (:func:`load_yaml`, :func:`dump_yaml`).
- :mod:`~psu_opt.io.values`: plain data for YAML and JSON, short reprs for messages.
- :mod:`~psu_opt.io.tables`: the CSV table reader and number parsing (:func:`read_table`), CSV text out.
- :mod:`~psu_opt.io.paths`: NAME_MAX/PATH_MAX policing, :func:`same_file`, :func:`glob_escape`.
- :mod:`~psu_opt.io.locks`: flock locks (:func:`directory_lock`).
- :mod:`~psu_opt.io.directories`: output directories swapped into place whole (:func:`atomic_directory`).
- :mod:`~psu_opt.io.outputs`: atomic file writes (:func:`write_text_atomic`) and :func:`check_outputs`.
"""

from __future__ import annotations

from psu_opt.io.directories import (COMPLETE_MARKER, OUTPUT_MARKER, TEMP_SUFFIX, _exchange, _remove_stale,
                                    atomic_directory, check_output_directory, check_private_folder)
from psu_opt.io.locks import LOCK_SUFFIX, directory_lock
from psu_opt.io.outputs import (FILE_TEMP_SUFFIX, STALE_TEMP_AGE_S, check_outputs, text_digest, write_csv_atomic,
                                write_text_atomic)
from psu_opt.io.paths import NAME_MAX, OPTIONS, PATH_MAX, TEMP_NAME_EXTRA, glob_escape, same_file
from psu_opt.io.reading import MAX_INPUT_BYTES, MAX_YAML_BYTES, read_bytes, read_text
from psu_opt.io.tables import (MAX_CELL, MAX_LINE_CHARS, Table, format_rows, number_problem, parse_number,
                               read_header, read_table)
from psu_opt.io.values import plain_data, short_key, short_repr
from psu_opt.io.yaml_files import MAX_YAML_ALIAS_NODES, MAX_YAML_DEPTH, dump_yaml, load_yaml

__all__ = [
    "COMPLETE_MARKER", "FILE_TEMP_SUFFIX", "LOCK_SUFFIX", "MAX_CELL", "MAX_INPUT_BYTES", "MAX_LINE_CHARS",
    "MAX_YAML_ALIAS_NODES", "MAX_YAML_BYTES", "MAX_YAML_DEPTH", "NAME_MAX", "OPTIONS", "OUTPUT_MARKER", "PATH_MAX",
    "STALE_TEMP_AGE_S", "TEMP_NAME_EXTRA", "TEMP_SUFFIX", "Table", "_exchange", "_remove_stale", "atomic_directory",
    "check_output_directory", "check_outputs", "check_private_folder", "directory_lock", "dump_yaml", "format_rows",
    "glob_escape", "load_yaml", "number_problem", "parse_number", "plain_data", "read_bytes", "read_header",
    "read_table", "read_text", "same_file", "short_key", "short_repr", "text_digest", "write_csv_atomic",
    "write_text_atomic",
]
