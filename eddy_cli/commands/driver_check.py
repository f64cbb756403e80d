"""``eddy-gym driver-check``: the coil-driver acceptance test (the wire protocol's rules against a device).

One line per rule, ``PASS|FAIL|SKIP <rule>: <measured>``, then how the device ended. Exit 0 only if
every rule passed and the device confirmed ``disarmed`` at zero; 1 if a rule failed or the end could
not be confirmed; 3 if none failed but some were skipped (not verified); 2 for bad arguments.
Currents are A (peak), times s.
"""

from __future__ import annotations

import argparse
import sys

from eddy_cli.commands.hardware import EXIT_FAULT, import_bridge
from eddy_cli.common import CliError, Command, positive_float, terminal_safe

__all__ = ["DRIVER_CHECK", "EXIT_SKIPPED", "cmd_driver_check"]

EXIT_SKIPPED = 3
"""No rule failed, but some were skipped: the device is not verified on them."""


def cmd_driver_check(args: argparse.Namespace) -> int:
    """Run every rule against ``--driver`` and print one line each as it is known."""
    from hardware_bridge.conformance import check_driver
    from hardware_bridge.transport import parse_driver_url

    try:
        address = parse_driver_url(args.driver)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    if not address.is_loopback and not args.confirm_hardware:
        raise CliError(
            f"--driver {address} is not on this machine: the check energises real coils "
            f"(up to {args.current:g} A); pass --confirm-hardware to run it"
        )
    if args.current <= 1.0:
        raise CliError(f"--current {args.current:g} A: must be above 1 A (the zero rules watch the current fall)")
    print(
        f"driver-check {address}: {args.current:g} A on every coil"
        + (", one set of limit + 1 A" if address.is_loopback or args.test_limit else "")
    )
    report = check_driver(
        address,
        current=args.current,
        test_limit=args.test_limit,
        timeout=args.reply_timeout,
        on_result=lambda r: print(terminal_safe(r.line()), flush=True),
    )
    failed = [r.rule for r in report.results if r.status == "FAIL"]
    skipped = [r.rule for r in report.results if r.status == "SKIP"]
    passed = len(report.results) - len(failed) - len(skipped)
    print(f"end: {terminal_safe(report.end)}")
    summary = f"{passed} passed, {len(failed)} failed, {len(skipped)} skipped"
    if failed or not report.ended_safe:
        why = f"failed: {', '.join(failed)}" if failed else "the device did not confirm disarmed at zero"
        print(f"{summary}: the driver does not conform ({why})", file=sys.stderr)
        return EXIT_FAULT
    if skipped:
        print(f"{summary}: not verified on {', '.join(skipped)}", file=sys.stderr)
        return EXIT_SKIPPED
    print(f"{summary}: the driver conforms to protocol 1")
    return 0


def _driver_check_flags(p: argparse.ArgumentParser) -> None:
    import_bridge(p)
    from hardware_bridge.conformance import DEFAULT_TEST_CURRENT

    p.add_argument("--driver", required=True, help="tcp://host:port or serial:///dev/ttyUSB0?baud=115200")
    p.add_argument(
        "--current", type=positive_float, default=DEFAULT_TEST_CURRENT,
        help="current commanded on every coil (A, peak; above 1 A)",
    )  # fmt: skip
    p.add_argument(
        "--confirm-hardware", action="store_true", help="allow running against a driver that is not on loopback"
    )
    p.add_argument(
        "--test-limit", action="store_true",
        help="send the one over-limit set (limit + 1 A) to a non-loopback device (otherwise that rule is skipped)",
    )  # fmt: skip
    p.add_argument("--reply-timeout", type=positive_float, default=0.5, help="longest wait for one reply (s)")
    p.set_defaults(run=cmd_driver_check)


DRIVER_CHECK = Command(
    "driver-check",
    "check a coil driver against the wire protocol (the acceptance test for driver firmware)",
    _driver_check_flags,
    description=(
        "Runs the wire protocol's rules against the device at --driver, one line per rule (PASS, FAIL or "
        "SKIP with the measured value), and always ends by commanding zero and disarming. Exit 0 only if "
        "every rule passed; 1 if one failed; 3 if some were skipped."
    ),
)
