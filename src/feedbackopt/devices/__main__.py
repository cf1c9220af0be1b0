"""``python -m feedbackopt.devices [--port N] [--v-max PU]``: serve the demo inverter fleet.

Four simulated SunSpec inverters (unit ids 1-4; SimBench 1-LV-rural1's PV at the day's peak,
:func:`feedbackopt.devices.demo.demo_plant`) on 127.0.0.1 until interrupted. It prints one
line with the address, then serves.
"""

from __future__ import annotations

import argparse
import sys
import threading


def main(argv: list[str] | None = None) -> int:
    """Serve the demo fleet; returns the exit status."""
    parser = argparse.ArgumentParser(prog="python -m feedbackopt.devices",
                                     description="Serve the demo SunSpec inverter fleet on 127.0.0.1.")
    parser.add_argument("--port", type=int, default=0, help="TCP port (default: a free one)")
    parser.add_argument("--v-max", type=float, default=1.028, help="upper voltage limit (pu)")
    args = parser.parse_args(argv)
    from ..errors import FeedbackOptError
    from .demo import demo_plant
    from .server import InverterFleetServer

    try:
        server = InverterFleetServer(demo_plant(v_max=args.v_max), port=args.port).start()
    except (FeedbackOptError, RuntimeError, OSError) as exc:
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return 2
    print(f"serving {len(server.unit_ids)} SunSpec inverters (unit ids "
          f"{server.unit_ids[0]}-{server.unit_ids[-1]}) on 127.0.0.1:{server.port}", flush=True)
    try:
        threading.Event().wait()
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
