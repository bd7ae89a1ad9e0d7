"""Console-script entry points: a Ctrl-C at any moment ends the program with one line.

The programs' modules import rclpy, numpy and the compiled kernels (about a second) before
their ``main`` runs and installs its own exit path (``nodes.ros.shutdown``). A Ctrl-C in
that second, or in a ``vehicle-energy`` command that does not handle it, raised
KeyboardInterrupt through the import machinery: a screen of traceback for a user who only
changed their mind. Here the import and the call are wrapped: KeyboardInterrupt prints
``PROGRAM: interrupted`` on stderr and exits 130 (128 + SIGINT, as a shell reports it).
What a program's ``main`` does on Ctrl-C (the node saves its state and exits 0) is
unchanged: it catches the interrupt itself, so none reaches this wrapper.
"""
import importlib
import signal
import sys

INTERRUPTED = 128 + signal.SIGINT


def run(program, module, function='main'):
    """Import ``module``, call its ``function()``; exit code, 130 on Ctrl-C (one line)."""
    try:
        return getattr(importlib.import_module(module), function)()
    except KeyboardInterrupt:
        # a further Ctrl-C must not interrupt this message or the interpreter's exit
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        print(f'{program}: interrupted', file=sys.stderr)
        return INTERRUPTED


def vehicle_energy():
    """``vehicle-energy`` (``nodes.cli.main``)."""
    return run('vehicle-energy', 'nodes.cli.main')


def energy_estimator():
    """``energy_estimator`` (``nodes.estimator_node``)."""
    return run('energy_estimator', 'nodes.estimator_node')


def can_bridge():
    """``can_bridge`` (``nodes.can_bridge``)."""
    return run('can_bridge', 'nodes.can_bridge')
