# Fake hardware for the scenarios, the same in the MicroPython VM and under CPython.
# No *args anywhere: a call with *args builds a tuple on the heap, and the firmware calls these
# from its control path (Drive.command), which must not allocate; the ESP32's are C functions.


class Pin:
    IN = 1  # ESP32 port values
    OUT = 3
    OPEN_DRAIN = 7
    PULL_UP = 1
    PULL_DOWN = 2
    IRQ_RISING = 1
    IRQ_FALLING = 2

    def __init__(self, id=None, mode=-1, pull=-1, value=None):
        self.id = id
        self.mode = mode
        self.level = 1 if value else 0
        self.writes = 0
        self.handler = None
        self.trigger = None

    def value(self, v=None):
        if v is None:
            return self.level
        self.level = 1 if v else 0
        self.writes += 1
        return None

    def irq(self, handler=None, trigger=None):
        self.handler = handler
        self.trigger = trigger
        return None


class PWM:
    def __init__(self, pin=None, freq=5000, duty_u16=0):
        self.pin = pin
        self.freq = freq
        self.duty = 0
        self.writes = 0
        self.duty_u16(duty_u16)

    def duty_u16(self, d=None):
        if d is None:
            return self.duty
        if not 0 <= d <= 65535:
            raise ValueError("duty_u16 must be from 0 to 65535")
        self.duty = d
        self.writes += 1
        return None


class Link:
    """What MotorNode needs of common.link.Link. record=False keeps only a count and the last
    message, so publishing through it allocates nothing of its own (for heap figures)."""

    def __init__(self, record=True):
        self.connected = True
        self.record = record
        self.published = []  # (topic, payload, retain) when recording
        self.count = 0
        self.last_topic = None
        self.last_payload = None
        self.polls = 0
        # set by MotorNode
        self.subscriptions = []
        self.will = None
        self.on_message = None
        self.on_up = None
        self.on_down = None
        self.before_block = None

    def publish(self, topic, payload, retain=False):
        self.count += 1
        self.last_topic = topic
        self.last_payload = payload
        if self.record:
            self.published.append((topic, payload, retain))
        return True

    def poll(self, now_ms):
        self.polls += 1
