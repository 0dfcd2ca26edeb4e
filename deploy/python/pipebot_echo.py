#!/usr/bin/env python3
"""Print live samples of a pipebot topic from Python, one JSON object per line.

A pipebot topic is an iceoryx2 publish-subscribe service; this script subscribes to it with
iceoryx2's Python binding and the ctypes structures `pipebot schema --python` generates:

    pip install iceoryx2==0.10.0                      # the daemon's iceoryx2 release
    pipebot schema --python -o deploy/python/pipebot_msgs.py
    python3 deploy/python/pipebot_echo.py pipebot/imu --root /run/pipebot/bus -n 10

The bus is the one of the configuration `pipebot schema` ran with, or `bus.root` and
`bus.prefix` of the daemon's pipebot.toml given with `--config`, or `--root` and `--prefix`. Like
`pipebot echo`, it polls: attaching costs the publisher nothing. Exit codes: 0 done,
1 the topic did not appear or went quiet, 2 usage (unknown topic, layout mismatch).
"""

import argparse
import json
import sys
import time

import iceoryx2 as iox2

import pipebot_msgs as pb


def open_service(node, topic, payload, timeout_s):
    """Opens the topic's service, waiting up to `timeout_s` for the daemon to create it."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return (
                node.service_builder(iox2.ServiceName.new(topic))
                .publish_subscribe(payload)
                .open()
            )
        except iox2.PublishSubscribeOpenError as e:
            reason = e.args[0] if e.args else str(e)
            if reason == "IncompatibleTypes":
                print(
                    f"pipebot_echo: {topic}: the daemon's payload is not {payload.TYPE_NAME} "
                    f"({payload.__name__}, {payload._layout_[0]} bytes): regenerate "
                    "pipebot_msgs.py with `pipebot schema --python` of that daemon",
                    file=sys.stderr,
                )
                sys.exit(2)
            if time.monotonic() >= deadline:
                print(
                    f"pipebot_echo: {topic}: no such service after {timeout_s:g} s ({reason}); "
                    "is the daemon running on this bus (--root, --prefix)?",
                    file=sys.stderr,
                )
                sys.exit(1)
            time.sleep(0.1)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("topic", nargs="?", default=pb.IMU, help="topic (default: %(default)s)")
    parser.add_argument("--config", metavar="FILE", help="the daemon's pipebot.toml ([bus])")
    parser.add_argument("--root", help=f"the bus's root directory (default: {pb.BUS_ROOT})")
    parser.add_argument("--prefix", help=f"the bus's shared-memory prefix (default: {pb.BUS_PREFIX})")
    parser.add_argument("-n", "--count", type=int, help="stop after N samples")
    parser.add_argument(
        "--timeout",
        type=float,
        default=10.0,
        metavar="S",
        help="give up when the topic does not appear or sends nothing for S seconds",
    )
    parser.add_argument("--poll-ms", type=float, default=5.0, metavar="MS")
    args = parser.parse_args()

    payload = pb.TOPICS.get(args.topic)
    if payload is None:
        parser.error(f"unknown topic {args.topic!r} (topics: {', '.join(pb.TOPICS)})")

    root, prefix = args.root, args.prefix
    if args.config:
        import tomllib  # Python 3.11+

        try:
            with open(args.config, "rb") as f:
                bus = tomllib.load(f).get("bus", {})
        except (OSError, tomllib.TOMLDecodeError) as e:
            parser.error(f"--config {args.config}: {e}")
        root = root or bus.get("root")
        prefix = prefix or bus.get("prefix")

    iox2.set_log_level_from_env_or(iox2.LogLevel.Warn)
    node = (
        iox2.NodeBuilder.new()
        .name(iox2.NodeName.new("pipebot-py-echo"))
        .config(pb.iceoryx2_config(root, prefix))
        .create(iox2.ServiceType.Ipc)
    )
    subscriber = open_service(node, args.topic, payload, args.timeout).subscriber_builder().create()

    received = 0
    last = time.monotonic()
    try:
        while args.count is None or received < args.count:
            sample = subscriber.receive()
            if sample is None:
                if time.monotonic() - last > args.timeout:
                    print(
                        f"pipebot_echo: {args.topic}: no sample for {args.timeout:g} s",
                        file=sys.stderr,
                    )
                    return 1
                time.sleep(args.poll_ms / 1000.0)
                continue
            # Copy out, then hand the shared-memory sample back at once: a subscriber may
            # hold only a couple of samples borrowed.
            message = pb.to_dict(sample.payload().contents)
            sample.delete()
            print(json.dumps(message), flush=True)
            received += 1
            last = time.monotonic()
    except (KeyboardInterrupt, BrokenPipeError):
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
