"""Replay a recorded run into the controller core, offline: what would it have sent?

    python -m tools.rig.recording.replay RUN.mcap [--out RUN.replay.mcap] [--lead-ms MS]
        [--gains JSON] [--v-max MM_S] [--heave] [--no-predict] [--no-feed-forward]
        [--reference level|first|drive] [--centre platform|base] [--set KEY=JSON]

The recorded IMU stream, board states and statuses go into a fresh PlatformController (the
core of tools.rig.controller: no threads, no I/O) at their recorded times, with the recorded
configuration (the MCAP metadata "controller") changed by the options given. It prints how
the set points it sends compare with the recorded ones and writes the replayed run (--out,
default RUN.replay.mcap) as a recording of its own (the inputs, the replayed controller's
outputs, the derived channels), to plot or open in Foxglove.

A recording made inside the controller process (tools.rig.controller --record, ./demo) has
the controller's clock and its polls (/controller/poll): with the recorded options the replay
reproduces the recorded set points bit for bit. One made by `record` beside the controller
has the recorder's receive times and no polls: the core is polled every 5 ms of log time,
and the set points come out close, not equal.

The boards' answers are what was recorded (open loop): with other options the legs in the
recording do not follow the new set points, so this shows what the controller would command
from the same sea, not how the platform would then have moved.
"""

import argparse
import json
import os
import sys

from mcap.reader import make_reader

from tools.rig.controller import PlatformController, parse_lead
from tools.rig.helptext import DefaultsHelpFormatter
from tools.rig.recording import channels as C
from tools.rig.recording import record as R
from tools.rig.recording.sinks import McapSink
from tools.rig.recording.tap import ControllerTap

POLL_NS = 5000000  # the controller's poll period when a recording has none (run_with_paho)


def open_readers(paths):
    """[(file, mcap reader)] for the files of a run (rotated parts in the order given)."""
    out = []
    for p in paths:
        f = open(p, "rb")
        out.append((f, make_reader(f)))
    return out


def metadata(paths):
    """{name: {key: value}} of the run's MCAP metadata (later files override earlier)."""
    meta = {}
    for f, r in open_readers(paths):
        with f:
            for m in r.iter_metadata():
                meta.setdefault(m.name, {}).update(m.metadata)
    return meta


def messages(paths):
    """(topic, schema name, log_time ns, data bytes) of every message, in recorded order."""
    for f, r in open_readers(paths):
        with f:
            for schema, channel, msg in r.iter_messages(log_time_order=False):
                yield channel.topic, schema.name if schema else "", msg.log_time, msg.data


def recorded_config(meta):
    c = meta.get("controller", {}).get("config")
    return json.loads(c) if c else {}


class Result:
    def __init__(self):
        self.recorded = []  # (log_time ns, payload bytes) of the recorded stewart/setpoints
        self.replayed = []  # the replay's
        self.exact = False  # a controller recording (its clock and polls)
        self.state = None
        self.reason = None

    def compare(self):
        """Figures: counts, how many set point messages are byte-identical in order, and the
        largest set point difference (pulses) between messages with the same stamp."""
        same = sum(1 for a, b in zip(self.recorded, self.replayed) if a[1] == b[1])
        rec = {}
        for _, d in self.recorded:
            body = json.loads(d)
            rec.setdefault(body["stamp"], body["set_point"])
        diff = 0.0
        matched = 0
        for _, d in self.replayed:
            body = json.loads(d)
            sp = rec.get(body["stamp"])
            if sp is not None:
                matched += 1
                diff = max(diff, max(abs(a - b) for a, b in zip(sp, body["set_point"])))
        return {
            "recorded": len(self.recorded),
            "replayed": len(self.replayed),
            "identical": same,
            "bit_for_bit": same == len(self.recorded) == len(self.replayed),
            "matched_stamps": matched,
            "max_set_point_diff_pulses": diff,
            "exact_timing": self.exact,
            "state": self.state,
            "reason": self.reason,
        }


def replay(paths, overrides=None, out=None, controller_class=None):
    """Run the recorded inputs through a fresh controller core; returns a Result. out: an
    MCAP path for the replayed run (or None)."""
    controller_class = controller_class or PlatformController
    if isinstance(paths, str):
        paths = [paths]
    meta = metadata(paths)
    cfg = recorded_config(meta)
    cfg.update(overrides or {})
    prefix = cfg.get("prefix", "stewart") + "/"
    clock = meta.get("clock", {})
    exact = clock.get("source") == "controller"
    base = int(clock["log_time_zero_ns"]) if exact else None
    created = meta.get("controller", {}).get("created_ns")
    res = Result()
    res.exact = exact
    t = [0]  # the controller's time, ns since base

    def make(publish, now):
        return controller_class(publish, now, cfg, log=lambda line: None)

    recorder = None
    if out:
        recorder = R.Recorder([McapSink(out)], prefix=cfg.get("prefix", "stewart"))
        tap = ControllerTap(
            recorder,
            base_ns=base or 0,
            run={"replay_of": json.dumps(list(paths)), "overrides": json.dumps(overrides or {})},
        )
        make = tap.wrap(make)
    sent = res.replayed

    def publish(topic, payload, retain=False):
        if topic == prefix + "setpoints":
            sent.append((t[0], payload.encode() if isinstance(payload, str) else payload))

    ctl = None
    next_poll = None
    try:
        for topic, _, log_ns, data in messages(paths):
            if base is None:
                base = log_ns - POLL_NS
            t[0] = log_ns - base
            if ctl is None:
                t0 = t[0]
                if created is not None:
                    t[0] = int(created)
                ctl = make(publish, lambda: t[0] / 1e9)
                t[0] = t0
            if not topic.startswith(prefix):
                if topic == C.POLL.topic:
                    ctl.poll()
                continue
            sub = topic[len(prefix) :]
            if C.is_controller_output(sub):
                if sub == "setpoints":
                    res.recorded.append((log_ns - base, bytes(data)))
                continue
            if not exact:  # poll on a 5 ms grid of log time, as run_with_paho's loop
                if next_poll is None:
                    next_poll = t[0]
                while next_poll <= t[0]:
                    now_saved = t[0]
                    t[0] = next_poll
                    ctl.poll()
                    t[0] = now_saved
                    next_poll += POLL_NS
            ctl.on_message(topic, bytes(data))
    finally:
        if recorder is not None:
            recorder.close()
    if ctl is not None:
        res.state, res.reason = ctl.state, ctl.reason
    return res


# -- the command line ------------------------------------------------------------------------------
def build_parser():
    ap = argparse.ArgumentParser(
        prog="stewart replay",
        description="Feed a recorded run into the controller core offline and compare the set "
        "points it sends with the recorded ones (options change the recorded "
        "configuration).",
        formatter_class=DefaultsHelpFormatter,
    )
    ap.add_argument("run", nargs="+", help="the run's MCAP file(s), rotated parts in order")
    ap.add_argument(
        "--out", help="the replayed run's MCAP file (default RUN.replay.mcap; '' for none)"
    )
    ap.add_argument("--lead-ms", type=parse_lead, metavar="MS|auto")
    ap.add_argument(
        "--gains",
        type=json.loads,
        metavar="JSON",
        help="gains sent to every leg (the boards' answers stay the recorded)",
    )
    ap.add_argument("--v-max", type=float, metavar="MM_S", help="the limiter's leg speed")
    ap.add_argument("--heave", action="store_true", default=None)
    ap.add_argument("--no-predict", action="store_true")
    ap.add_argument("--no-feed-forward", action="store_true")
    ap.add_argument("--reference", choices=["level", "first", "drive"])
    ap.add_argument("--centre", choices=["platform", "base"])
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=JSON",
        help="any controller option (tools.rig.controller.DEFAULTS), e.g. ramp_s=1.0",
    )
    return ap


def overrides_from_args(args):
    o = {}
    if args.lead_ms is not None:
        o["lead_s"] = args.lead_ms
    if args.gains is not None:
        o["gains"] = args.gains or None
    if args.v_max is not None:
        o["v_max"] = args.v_max / 1000.0
    if args.heave:
        o["heave"] = True
    if args.no_predict:
        o["predict"] = False
    if args.no_feed_forward:
        o["feed_forward"] = False
    if args.reference:
        o["reference"] = args.reference
    if args.centre:
        o["centre"] = args.centre
    for kv in args.set:
        k, _, v = kv.partition("=")
        o[k] = json.loads(v)
    return o


def main(argv=None):
    args = build_parser().parse_args(argv)
    o = overrides_from_args(args)
    if args.out is None:
        args.out = os.path.splitext(args.run[0])[0] + ".replay.mcap"
    res = replay(args.run, o, out=args.out or None)
    f = res.compare()
    print("replay: %s%s" % (", ".join(args.run), (" with %s" % json.dumps(o)) if o else ""))
    print(
        "replay: timing %s"
        % (
            "exact (a controller recording)"
            if f["exact_timing"]
            else "approximate (no controller clock: polled every 5 ms)"
        )
    )
    print(
        "replay: set points recorded %d, replayed %d, identical %d (%s)"
        % (
            f["recorded"],
            f["replayed"],
            f["identical"],
            "bit for bit" if f["bit_for_bit"] else "they differ",
        )
    )
    print(
        "replay: largest set point difference at the same stamp %.4f pulses (%d stamps)"
        % (f["max_set_point_diff_pulses"], f["matched_stamps"])
    )
    print("replay: controller ends %s%s" % (f["state"], ": " + f["reason"] if f["reason"] else ""))
    if args.out:
        print("replay: written to %s" % args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
