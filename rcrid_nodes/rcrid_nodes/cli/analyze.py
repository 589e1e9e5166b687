"""Identify the model set from recorded bags, offline (no ROS graph), and write the results.

``rcrid analyze BAG [BAG ...] [--output DIR] [--config FILE]`` reads each bag with
:func:`rcrid_nodes.bag.read_bag` (a bag recorded by another rig with ``--topic-map MAP``
through :func:`rcrid_nodes.foreign_bag.read_foreign_bag`, with ``--plan`` / ``--controller``
files where the bag carries none; docs/your_own_stage.md), runs
:func:`rcrid_nodes.pipeline.identify` (the same function the identification node runs)
and writes ``results.json``, ``results.npz``, ``summary.txt`` and the plots with
``Results.save``. Progress goes to stderr as a bar; the summary to stdout. The results
folder is replaced atomically (``Results.save``): an interrupted, refused or disk-full run
leaves an earlier result there intact. Exit status 0 on success, 1 when a bag, the topic
map or the pipeline fails (the error names the bag, topic or stage), 2 on bad arguments
(a missing bag, map, plan or controller file), 130 on Ctrl-C; with ``--strict`` 3 when
the result carries warnings (the summary's WARNINGS say what and where).
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path
from typing import Any, TextIO

from rcrid_nodes.errors import TopicMapError

#: Exit statuses (``EXIT_WARNINGS`` only with ``--strict``).
EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_WARNINGS = 0, 1, 2, 3


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``analyze`` arguments to ``parser``."""
    parser.add_argument("bags", nargs="+", metavar="BAG", help="bag directory or .mcap file")
    parser.add_argument("--output", "-o", default=None, metavar="DIR",
                        help="results folder (default: results/<name of the first bag>)")
    parser.add_argument("--config", default=None, metavar="FILE",
                        help="pipeline configuration (YAML or JSON; default: built-in defaults)")
    parser.add_argument("--no-plots", action="store_true", help="write results.json/npz only")
    parser.add_argument("--topic-map", default=None, metavar="FILE",
                        help="read bags recorded by another rig (ros2 bag record): the YAML map "
                             "of topics, types and fields of y, u, r1, r2, the sample time and "
                             "how the sample index is recovered (docs/your_own_stage.md)")
    parser.add_argument("--plan", default=None, metavar="FILE",
                        help="with --topic-map: the plan the excitation ran, where the bag "
                             "carries none (must equal the bag's if it does)")
    parser.add_argument("--controller", default=None, metavar="FILE",
                        help="with --topic-map: the controller that closed the loop (.json, "
                             ".yaml, .npz), where the bag carries none")
    parser.add_argument("--allow-truncated", action="store_true",
                        help="analyse what a truncated / stopped bag holds (complete chunks; "
                             "experiments not fully recorded are left out)")
    parser.add_argument("--parallel", choices=("processes", "threads"), default="processes",
                        help="how independent stages run side by side: forked worker "
                             "processes (default; about two times faster on two cores) or "
                             "threads; the results are the same (README, Decisions)")
    parser.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    parser.add_argument("--strict", action="store_true",
                        help="exit 3 when the result carries warnings (gamma only an estimate, "
                             "set uninformative, validation too coarse, ...): for scripts "
                             "that must not go on with such a set")


class ProgressBar:
    """A one-line text progress bar for the pipeline's ``progress(stage, fraction)`` callback.

    Parameters
    ----------
    stream : file
        Where to draw (stderr); on a non-terminal stream one line per stage is written.
    width : int
        Bar width in characters.

    """

    def __init__(self, stream: TextIO = sys.stderr, width: int = 30) -> None:
        self.stream = stream
        self.width = width
        self.tty = bool(getattr(stream, "isatty", lambda: False)())
        self.t0 = time.monotonic()
        self._last_stage = None

    def __call__(self, stage: str, fraction: float) -> None:
        """Draw ``stage`` at ``fraction`` (0..1) of the whole computation."""
        fraction = min(max(float(fraction), 0.0), 1.0)
        filled = int(round(fraction * self.width))
        text = (f"[{'#' * filled}{'.' * (self.width - filled)}] {100 * fraction:5.1f} % "
                f"{time.monotonic() - self.t0:6.1f} s  {stage}")
        if self.tty:
            self.stream.write("\r" + text[:120].ljust(120))
        elif stage != self._last_stage:
            self.stream.write(text + "\n")
        self._last_stage = stage
        self.stream.flush()

    def close(self) -> None:
        """End the bar's line."""
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


def load_config(path: str | Path) -> Any:
    """Read a pipeline configuration file for :func:`rcrid_nodes.pipeline.identify`.

    Parameters
    ----------
    path : str or Path
        YAML or JSON file with the fields of ``PipelineConfig``.

    Returns
    -------
    rcrid_nodes.pipeline.PipelineConfig
        The configuration.

    Raises
    ------
    rcrid_nodes.pipeline.PipelineError
        If the file does not parse, is not a mapping, has unknown keys or out-of-range
        values (named, with the valid range).
    OSError
        If the file does not exist or cannot be read.

    """
    from rcrid_nodes.pipeline import PipelineConfig

    return PipelineConfig.from_yaml(path)  # YAML is a superset of JSON


def analyze(bags: list[str], output: str | Path, config_path: str | None = None,
            plots: bool = True, progress: Any = None,
            allow_truncated: bool = False, topic_map: str | None = None,
            plan_path: str | None = None,
            controller_path: str | None = None,
            parallel: str = "processes") -> tuple[Any, dict[str, Path]]:
    """Read ``bags``, identify, save to ``output``: the command without argument parsing.

    Parameters
    ----------
    bags : list of str
        Bag directories or ``.mcap`` files.
    output : str or Path
        Results folder.
    config_path : str, optional
        Pipeline configuration file.
    plots : bool
        Write the PNG figures too.
    progress : callable, optional
        ``progress(stage, fraction)``, also called while reading the bags.
    allow_truncated : bool
        Use what a truncated or stopped bag holds (every complete chunk); experiments the
        samples do not fully cover are left out by the pipeline.
    topic_map : str, optional
        Topic map file: read the bags as recorded by another rig
        (:func:`rcrid_nodes.foreign_bag.read_foreign_bag`).
    plan_path, controller_path : str, optional
        With ``topic_map``: plan and controller files, for bags that carry none.
    parallel : {"processes", "threads"}
        Passed to :func:`rcrid_nodes.pipeline.identify` (forked workers by default: this
        process runs no other thread; the same results either way).

    Returns
    -------
    results : rcrid_nodes.results.Results
        The results.
    paths : dict
        Files written.

    Raises
    ------
    rcrid_nodes.errors.BagError
        If a bag cannot be read (message names the bag).
    ValueError
        From the configuration or the pipeline.

    """
    from rcrid_nodes.bag import read_bag
    from rcrid_nodes.pipeline import identify

    config = load_config(config_path) if config_path else None
    if topic_map is None:
        if plan_path or controller_path:
            raise TopicMapError("--plan and --controller are for bags read through --topic-map; "
                                "rcrid's own bags carry their plan and controller")

        def read(bag: str) -> Any:
            return read_bag(bag, allow_truncated=allow_truncated, planned_reference=True)
    else:
        from rcrid_nodes.controller import load_controller
        from rcrid_nodes.foreign_bag import read_foreign_bag
        from rcrid_nodes.plan import load_plan
        from rcrid_nodes.topic_map import load_topic_map

        tmap = load_topic_map(topic_map)
        plan = load_plan(plan_path) if plan_path else None
        controller = load_controller(controller_path) if controller_path else None

        def read(bag: str) -> Any:
            return read_foreign_bag(bag, tmap, plan=plan, controller=controller,
                                    allow_truncated=allow_truncated, planned_reference=True)
    records = []
    for bag in bags:
        if progress:
            progress(f"reading {bag}", 0.0)
        records.append(read(bag))
        if progress:
            progress(f"read {bag} ({records[-1].n_samples} samples)", 0.0)
    results = identify(records, config, progress=progress, parallel=parallel)
    paths = results.save(output, plots=plots)
    return results, paths


def run(args: argparse.Namespace) -> int:
    """Run ``rcrid analyze``; returns the exit status."""
    from rcrid_nodes.results import format_summary

    for bag in args.bags:
        if not Path(bag).exists():
            print(f"rcrid analyze: error: bag {bag}: no such file or directory", file=sys.stderr)
            return EXIT_USAGE
    for option in ("topic_map", "plan", "controller"):
        path = getattr(args, option)
        if path is not None and not Path(path).is_file():
            print(f"rcrid analyze: error: --{option.replace('_', '-')} {path}: no such file",
                  file=sys.stderr)
            return EXIT_USAGE
    if (args.plan or args.controller) and not args.topic_map:
        print("rcrid analyze: error: --plan and --controller need --topic-map (rcrid's own bags "
              "carry their plan and controller)", file=sys.stderr)
        return EXIT_USAGE
    output = Path(args.output) if args.output else Path("results") / Path(args.bags[0]).resolve().name
    bar = None if args.quiet else ProgressBar(sys.stderr)
    try:
        results, paths = analyze(args.bags, output, args.config, plots=not args.no_plots, progress=bar,
                                 allow_truncated=args.allow_truncated, topic_map=args.topic_map,
                                 plan_path=args.plan, controller_path=args.controller,
                                 parallel=args.parallel)
    except (ValueError, OSError) as exc:  # BagError, PlanError, config and pipeline errors
        if bar:
            bar.close()
        print(f"rcrid analyze: error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:  # Results.save removed its temporary folder
        if bar:
            bar.close()
        print(f"rcrid analyze: interrupted; {output} left as it was", file=sys.stderr)
        return 128 + signal.SIGINT
    if bar:
        bar.close()
    print(format_summary(results))
    print(f"results: {output}")
    for kind, path in paths.items():
        print(f"  {kind:<10} {path}")
    return EXIT_WARNINGS if args.strict and results.headline.warnings else EXIT_OK
