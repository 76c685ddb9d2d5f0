"""What runs on the rig's host: the platform controller, the site (configuration, secrets,
Mosquitto files), deploying to boards, the serial monitor, the firmware image."""
