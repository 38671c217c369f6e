"""The ``tune`` command's arguments, apart from the command itself: building the parser must
not import the fits (scipy), which every other command would then pay for at start-up."""

from __future__ import annotations

from typing import Any, Callable

from skinframe.tune.experiment import MODES


def add_parser(sub: Any, parse_speed: Callable[[str], float], positive: Callable[[str], float]) -> None:
    """The ``tune`` command's arguments."""
    tune = sub.add_parser("tune", help="identify the patches' models by step tests and write them into the layout")
    tune.add_argument("layout")
    tune.add_argument("--loop", action="append", metavar="LOOP", help="tune this loop (repeat; default: every loop)")
    tune.add_argument("--patch", metavar="GLOB", help="fit and write only the patches matching GLOB")
    tune.add_argument("--mode", choices=MODES, default="both", help="which steps to run (default both)")
    tune.add_argument("--write", action="store_true", help="write the accepted models into the layout (shows the "
                                                         "diff first)")
    tune.add_argument("--set", dest="set_name", metavar="NAME",
                      help="the model set's name in the layout (default <skin>-tuned)")
    tune.add_argument("--from", dest="from_record", metavar="CSV",
                      help="fit a recorded tune (or any record of setpoint steps from rest) instead of running one")
    tune.add_argument("--record", metavar="CSV", help="where the raw data go (default tune-<skin>-<time>.csv; a file "
                                                      "already there is kept, renamed run.1.csv for run.csv)")
    tune.add_argument("--speed", type=parse_speed, default=None,
                      help="max (simulated devices only; their default), 1 (real time; hardware's default) or a factor")
    tune.add_argument("--emulate", action="store_true", help="drive emulated reference boards instead of the "
                                                             "layout's can and serial boards")
    tune.add_argument("--seed", type=int, default=None, help="seed of the emulated boards")
    tune.add_argument("--step-fraction", type=positive, default=0.25, metavar="F",
                      help="step size as a share of the Peltier's range (default 0.25)")
    tune.add_argument("--rest-rate", type=positive, default=0.05, metavar="C_PER_MIN",
                      help="at rest below this drift, degC per minute (default 0.05)")
    tune.add_argument("--rest-timeout", type=positive, default=3600.0, metavar="S",
                      help="abort if there is no rest after this long (default 3600 s)")
    tune.add_argument("--max-step", type=positive, default=None, metavar="S",
                      help="longest a step is held if it does not settle (default 8 prior time constants, at least "
                           "an hour)")
    tune.add_argument("--pump-off", dest="pump_off", type=float, default=None, metavar="S",
                      help="how long the last phase holds pump and Peltier off, for the observer's network (0: no "
                           "such phase; default the network's slower pump-off time constant, 120 to 900 s)")
    tune.add_argument("--noise", type=positive, default=0.01, metavar="C",
                      help="sensor noise (degC) the fits and the early stop judge against (default 0.01)")
    tune.add_argument("--plot", metavar="FILE", help="also draw measured against fitted (PNG or PDF; matplotlib)")
