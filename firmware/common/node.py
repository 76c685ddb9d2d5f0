# What every board's node shares (SPEC §9.2): its own topics, the link's wiring (last will,
# subscriptions, callbacks), commands on stewart/cmd and stewart/node/<node>/cmd, error
# reports that a flood cannot turn into a flood of its own (and whose last count is never
# lost), link faults reported once the link is back, and the retained status.
import json
from time import ticks_add, ticks_diff, ticks_ms

from common.clock import Uptime
from common.log import log
from common import wire
from common.update import Updater
from common.version import VERSION

_ERROR_GAP_MS = 200  # errors closer than this are counted, not each published

# Every board kind's commands: one arriving on the broadcast topic that this kind does not
# have is meant for the other kind and ignored; an unknown one is an error.
ALL_COMMANDS = ("home", "idle", "drive", "stop", "tune", "reset", "calibrate")
UPDATE_BLOCKS = ("drive", "tune")  # refused while an update is staged (docs/UPDATES.md)


class Node:
    kind = "board"

    def __init__(self, config, link):
        self.name = config["node"]
        self.prefix = config["mqtt"]["prefix"]
        own = self.prefix + "/node/" + self.name
        self.topic_status = own + "/status"
        self.topic_error = own + "/error"
        self.topic_update = own + "/update/state"
        self.link = link
        self.fault = None  # why the board cannot do its job, or None
        now = ticks_ms()
        self._uptime = Uptime(now)
        self._last_error_ms = ticks_add(now, -10 * _ERROR_GAP_MS)
        self.errors_suppressed = 0  # refusals counted since the last report was sent
        self._suppressed_about = None  # (what, reason) of the newest of them
        self._link_faults = 0  # link.faults already reported
        self._handlers = {}
        self._commands = {}
        self._command_names = []  # in order (MicroPython's dicts are not)
        self._broadcast = (self.prefix + "/cmd").encode()
        link.subscriptions = []
        link.on_message = self.on_message
        link.on_oversize = self._on_oversize
        link.on_up = self._on_link_up
        link.after_poll = self._after_link_poll
        link.will = (self.topic_status, json.dumps({"online": False, "node": self.name}))
        self.handle(self.prefix + "/cmd", self._on_cmd)
        self.handle(own + "/cmd", self._on_cmd)
        self.updater = Updater(self)  # firmware updates (common/update.py, SPEC §9.2)
        self.handle(own + "/update/cmd", self._on_update_cmd)
        self.handle(own + "/update/chunk", self.updater.on_chunk)

    def handle(self, topic, handler, newest_only=False):
        """Subscribe to `topic`; handler(msg) raises ValueError for what it refuses.
        newest_only: of the messages read in one poll only the newest is handled, the
        backlog is dropped (set points: the last one is the one that counts)."""
        t = topic.encode()
        self._handlers[t] = handler
        if newest_only:
            self.link.latest.add(t)
        self.link.subscriptions.append(topic)

    def command(self, name, handler):
        """handler(payload dict) returns None when done, or why it refused."""
        self._commands[name] = handler
        self._command_names.append(name)

    def state_name(self):
        raise NotImplementedError

    def update_refused(self):
        """None when the board's state allows an update to begin or switch, else why not."""
        return None

    # The loop guard's call (common/guard.py; a soft timer, while the loop is held): a node
    # whose board moves something defines standstill() to command it to stop; None: the
    # board has nothing to stop and runs no guard.
    standstill = None

    def on_loop_held(self, held_ms):
        """The loop guard tripped: the loop had been held `held_ms` (drives at standstill)."""
        self.report(
            "loop",
            "the loop was held for %d ms: drives commanded to standstill" % held_ms,
            force=True,
        )

    # -- messages ---------------------------------------------------------------------------
    def on_message(self, topic, msg):
        """Hand msg to its handler; False if the handler refused it (the link then tries an
        older message of a newest-only topic), else True."""
        handler = self._handlers.get(topic)
        if handler is None:
            return True
        self._topic = topic
        try:
            handler(msg)
        except ValueError as e:
            self.report(topic.decode(), str(e))
            return False
        except Exception as e:  # a bug must not take the board down
            self.report(topic.decode(), "internal error: %r" % e, force=True)
            return False
        return True

    def _on_oversize(self, topic, length):
        what = topic.decode() if topic is not None else "mqtt"
        self.report(
            what,
            "payload of %d bytes is over the %d-byte limit: dropped unread"
            % (length, self.link.max_packet),
        )

    def _on_cmd(self, msg):
        d = wire.decode(msg)
        name = d.get("cmd")
        handler = self._commands.get(name) if isinstance(name, str) else None
        if handler is None:
            if self._topic == self._broadcast and name in ALL_COMMANDS:
                return  # another kind's command
            raise ValueError("unknown cmd %r (one of %s)" % (name, ", ".join(self._command_names)))
        if name in UPDATE_BLOCKS and self.updater.busy():
            why = "an update is being staged: wait for it or abort it"
        else:
            why = handler(d)
        if why is not None:
            self.report("cmd", "%s refused: %s" % (name, why), force=True)

    def _on_update_cmd(self, msg):
        self.updater.on_cmd(wire.decode(msg))

    # -- publishing -------------------------------------------------------------------------
    def publish_update(self, d, retain=False):
        """The update's state (common/update.py) on stewart/node/<node>/update/state."""
        d["node"] = self.name
        d["running"] = VERSION
        self.link.publish(self.topic_update, json.dumps(d), retain)

    def report(self, what, reason, force=False):
        """An error on the wire and in the log; bursts are counted, not each sent: the
        count goes out with the next report, or on its own once the gap has passed."""
        now = ticks_ms()
        if not force and ticks_diff(now, self._last_error_ms) < _ERROR_GAP_MS:
            self.errors_suppressed += 1
            self._suppressed_about = (what, reason)
            return
        if self._send_error(now, what, reason, self.errors_suppressed):
            self.errors_suppressed = 0
            self._suppressed_about = None
        else:  # not on the wire (link down): counted, so the next report carries it
            self.errors_suppressed += 1
            self._suppressed_about = (what, reason)

    def _send_error(self, now, what, reason, suppressed):
        self._last_error_ms = now
        log("error", "%s: %s" % (what, reason))
        return self.link.publish(
            self.topic_error,
            json.dumps(
                {
                    "node": self.name,
                    "about": what,
                    "error": reason,
                    "state": self.state_name(),
                    "suppressed": suppressed,
                }
            ),
        )

    def _after_link_poll(self, now):
        try:
            self.updater.step(now, self.link.connected)
        except Exception as e:  # a flash error: the update ends, the board goes on
            self.updater.fail("internal error: %r" % (e,))
        if (
            self.errors_suppressed
            and self.link.connected
            and ticks_diff(now, self._last_error_ms) >= _ERROR_GAP_MS
        ):
            # the newest refusal counted goes out now, carrying the count of the others
            what, reason = self._suppressed_about or ("error", "refused")
            if self._send_error(now, what, reason, self.errors_suppressed - 1):
                self.errors_suppressed = 0
                self._suppressed_about = None

    def _on_link_up(self):
        self.publish_status()
        self.updater.on_link_up()
        link = self.link
        if link.faults > self._link_faults and link.last_error is not None:
            self._send_error(
                ticks_ms(),
                "link",
                "%s (%d link faults since boot)" % (link.last_error, link.faults),
                0,
            )
        self._link_faults = link.faults

    def status(self):
        return {
            "online": True,
            "node": self.name,
            "kind": self.kind,
            "state": self.state_name(),
            "fault": self.fault,
            "uptime_ms": self._uptime.ms,
            "version": VERSION,
            "wifi_pm": self.link.wifi_pm,
        }

    def publish_status(self):
        self.link.publish(self.topic_status, json.dumps(self.status()), True)
