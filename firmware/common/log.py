# One line per event on the console (the serial monitor reads it): "<ms> <tag> <text>".
from time import ticks_ms


def log(tag, text):
    print("%d %s %s" % (ticks_ms(), tag, text))
