# A board's entry point (SPEC §9.1): the stable loader (loader.py) picks the image to boot,
# the one deploy put on the flash or one an update staged, and runs its kind's main.py.
import loader

loader.start()
