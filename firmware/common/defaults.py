# Defaults every board shares (SPEC §9.1 board.json); board.json's "mqtt" and "wifi" override
# them key by key (common/config.py merge).

MQTT = {
    "host": "127.0.0.1",
    "port": 1883,
    "user": "",
    "password": "",
    "prefix": "stewart",  # the topic prefix (SPEC §9)
    "keepalive": 10,  # s
    "connect_timeout": 0.4,  # s
}

WIFI = {"ssid": "", "password": ""}
