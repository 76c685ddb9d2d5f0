# What every board's node shares (SPEC §9.2): its own topics, the link's wiring (last will,
# subscriptions, callbacks), commands on stewart/cmd and stewart/node/<node>/cmd, error
# reports that a flood cannot turn into a flood of its own, and the retained status.
import json
from time import ticks_add, ticks_diff, ticks_ms

from common.clock import Uptime
from common.log import log
from common import wire
from common.version import VERSION

_ERROR_GAP_MS = 200  # errors closer than this are counted, not each published

# Every board kind's commands: one arriving on the broadcast topic that this kind does not
# have is meant for the other kind and ignored; an unknown one is an error.
ALL_COMMANDS = ("home", "idle", "drive", "stop", "tune", "reset", "calibrate")


class Node:
    kind = "board"

    def __init__(self, config, link):
        self.name = config["node"]
        self.prefix = config["mqtt"]["prefix"]
        own = self.prefix + "/node/" + self.name
        self.topic_status = own + "/status"
        self.topic_error = own + "/error"
        self.link = link
        self.fault = None  # why the board cannot do its job, or None
        now = ticks_ms()
        self._uptime = Uptime(now)
        self._last_error_ms = ticks_add(now, -10 * _ERROR_GAP_MS)
        self.errors_suppressed = 0
        self._handlers = {}
        self._commands = {}
        self._command_names = []  # in order (MicroPython's dicts are not)
        self._broadcast = (self.prefix + "/cmd").encode()
        link.subscriptions = []
        link.on_message = self.on_message
        link.on_up = self.publish_status
        link.will = (self.topic_status, json.dumps({"online": False, "node": self.name}))
        self.handle(self.prefix + "/cmd", self._on_cmd)
        self.handle(own + "/cmd", self._on_cmd)

    def handle(self, topic, handler):
        """Subscribe to `topic`; handler(msg) raises ValueError for what it refuses."""
        self._handlers[topic.encode()] = handler
        self.link.subscriptions.append(topic)

    def command(self, name, handler):
        """handler(payload dict) returns None when done, or why it refused."""
        self._commands[name] = handler
        self._command_names.append(name)

    def state_name(self):
        raise NotImplementedError

    # -- messages ---------------------------------------------------------------------------
    def on_message(self, topic, msg):
        handler = self._handlers.get(topic)
        if handler is None:
            return
        self._topic = topic
        try:
            handler(msg)
        except ValueError as e:
            self.report(topic.decode(), str(e))
        except Exception as e:  # a bug must not take the board down
            self.report(topic.decode(), "internal error: %r" % e, force=True)

    def _on_cmd(self, msg):
        d = wire.decode(msg)
        name = d.get("cmd")
        handler = self._commands.get(name) if isinstance(name, str) else None
        if handler is None:
            if self._topic == self._broadcast and name in ALL_COMMANDS:
                return  # another kind's command
            raise ValueError("unknown cmd %r (one of %s)" % (name, ", ".join(self._command_names)))
        why = handler(d)
        if why is not None:
            self.report("cmd", "%s refused: %s" % (name, why), force=True)

    # -- publishing -------------------------------------------------------------------------
    def report(self, what, reason, force=False):
        """An error on the wire and in the log; bursts are counted, not each sent."""
        now = ticks_ms()
        if not force and ticks_diff(now, self._last_error_ms) < _ERROR_GAP_MS:
            self.errors_suppressed += 1
            return
        self._last_error_ms = now
        log("error", "%s: %s" % (what, reason))
        self.link.publish(self.topic_error, json.dumps({
            "node": self.name, "about": what, "error": reason, "state": self.state_name(),
            "suppressed": self.errors_suppressed}))
        self.errors_suppressed = 0

    def status(self):
        return {"online": True, "node": self.name, "kind": self.kind,
                "state": self.state_name(), "fault": self.fault, "uptime_ms": self._uptime.ms,
                "version": VERSION}

    def publish_status(self):
        self.link.publish(self.topic_status, json.dumps(self.status()), True)
