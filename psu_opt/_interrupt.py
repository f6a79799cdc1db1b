"""The exit of an interrupted run: status 130, and not the SIGINT CPython may send itself on exit.

CPython records a KeyboardInterrupt that escaped code it ran (``_Py_UnhandledKeyboardInterrupt``)
and, at exit, ends the process by SIGINT instead of with its status. A Ctrl-C that lands while
modules are imported can leave that record set although psu-opt handled the interrupt (said
"psu-opt: interrupted" and returns 130): then the process ended by the signal (status -2) in
about one try in twenty. Running an empty statement through the interpreter's own entry point
clears the record (each run starts by clearing it), so the status stays 130.
"""

from __future__ import annotations


def forget_unhandled_interrupt() -> None:
    """Clear CPython's record of an unhandled KeyboardInterrupt (module docstring); never raises."""
    try:
        import ctypes

        ctypes.pythonapi.PyRun_SimpleString(b"pass")
    except Exception:  # noqa: BLE001 - another interpreter (PyPy) or no ctypes: nothing to clear
        pass
