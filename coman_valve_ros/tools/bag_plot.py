"""bag_plot: PNG plots of a recorded run (paper Figs. 7-9 and the valve angle).

Usage::

    bag_plot BAG [--out DIR] [--recover]
    bag_plot --compare LABEL=BAG LABEL=BAG ... --out FILE.png     (paper Fig. 10: Eq. (6) of several runs)

``BAG`` is a bag directory or ``.mcap`` file; ``DIR`` defaults to ``<bag dir>/plots``. Prints the files
written and, for every figure, what the bag lacks. Exit status 2 if the bag cannot be read (a damaged
bag is named with the byte offset; ``--recover`` plots its readable part) or the plots cannot be written, 1 if
the bag has none of the figures' topics.
See :mod:`coman_valve_ros.tools.plots` for the content of each figure.
"""
from __future__ import annotations

import argparse
import struct
import sys

from coman_valve_ros.recording import BagCorruptError, BagError
from coman_valve_ros.tools.plots import PlotReport, plot_bag, plot_bag_report, plot_update_law_comparison

__all__ = ['PlotReport', 'main', 'plot_bag', 'plot_bag_report']


def _compare(pairs: list[str], out: str) -> int:
    """``bag_plot --compare``: the Fig. 10 comparison; exit status (0, or 2 with the reason on stderr)."""
    bags = {}
    for pair in pairs:
        label, sep, path = pair.partition('=')
        if not sep or not label or not path:
            print(f'bag_plot: ERROR: --compare takes LABEL=BAG, got {pair!r}', file=sys.stderr)
            return 2
        bags[label] = path
    try:
        print(f'wrote {plot_update_law_comparison(bags, out)}')
    except (BagError, ValueError, OSError) as err:
        print(f'bag_plot: ERROR: {err}', file=sys.stderr)
        return 2
    return 0


def main(args: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog='bag_plot', description=__doc__.split('\n\n')[0])
    parser.add_argument('bag', nargs='?', help='bag directory or .mcap file')
    parser.add_argument('--out', default=None, help='output folder (default <bag dir>/plots); with --compare the '
                        'PNG file (default fig10_update_law.png)')
    parser.add_argument('--recover', action='store_true', help='plot the readable part of a damaged bag')
    parser.add_argument('--compare', nargs='+', metavar='LABEL=BAG', default=None,
                        help="Fig. 10: e_x and k_x_d of the first Rotate of each bag, e.g. '2 Nm=bags/run_a'")
    options = parser.parse_args(args)
    if options.compare is not None:
        sys.exit(_compare(options.compare, options.out or 'fig10_update_law.png'))
    if options.bag is None:
        parser.error('a BAG (or --compare) is needed')
    try:
        report = plot_bag_report(options.bag, options.out, recover=options.recover)
    except BagCorruptError as err:
        print(f'bag_plot: ERROR: {err}\n  (use --recover to plot the readable part)', file=sys.stderr)
        sys.exit(2)
    except BagError as err:
        print(f'bag_plot: ERROR: {err}', file=sys.stderr)
        sys.exit(2)
    except OSError as err:            # --out not writable, an existing file, disk full
        print(f'bag_plot: ERROR: cannot write the plots: {err}', file=sys.stderr)
        sys.exit(2)
    except (ValueError, struct.error, AttributeError, KeyError) as err:
        # a schema this reader cannot decode (an older ImpedanceState, a message cut short inside a chunk)
        print(f'bag_plot: ERROR: cannot decode the bag\'s messages: {type(err).__name__}: {err}', file=sys.stderr)
        sys.exit(2)
    for path in report.paths:
        print(f'wrote {path}')
    if report.stiffness_ratio_rotate:
        print('realized / desired stiffness during Rotate (median): ' + '; '.join(
            f'{side} ' + ' '.join(f'{axis} {ratio:g}' for axis, ratio in axes.items())
            for side, axes in report.stiffness_ratio_rotate.items()))
    for line in report.missing:
        print(f'missing: {line}')
    for line in report.problems:
        print(f'damaged bag (plotted the readable part): {line}')
    if not report.paths:
        print('bag_plot: nothing to plot: none of the topics of the figures is in the bag', file=sys.stderr)
        sys.exit(1)


if __name__ == '__main__':
    main()
