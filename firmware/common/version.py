# The firmware's version, reported in every board's status (SPEC §9.2 `version`). A board image
# built by tools/rig/image.py replaces this file with the release and git commit of the tools
# that built it (e.g. "0.2.0+g72c4432"); "dev" is what runs without an image (lockstep tests).
VERSION = "dev"
