"""Example A50 reports and responses as published by Water Linked (waterlinked/docs:
docs/dvl/dvl-json-protocol.md, json_v3.x), the conformance vectors for drivers.dvl.a50.
docs/protocols.md 2.1 describes the same fields but quotes no full example."""

from __future__ import annotations

VELOCITY = """{
  "time": 106.3935775756836,
  "vx": -3.713480691658333e-05,
  "vy": 5.703703573090024e-05,
  "vz": 2.4990416932269e-05,
  "fom": 0.00016016385052353144,
  "covariance": [
    [2.4471841442164077e-08, -3.3937477272871774e-09, -1.6659699175747278e-09],
    [-3.3937477272871774e-09, 1.4654466085062268e-08, 4.0409570134514183e-10],
    [-1.6659699175747278e-09, 4.0409570134514183e-10, 1.5971971523143225e-09]
  ],
  "altitude": 0.4949815273284912,
  "transducers": [
    {"id": 0, "velocity": 0.00010825289791682735, "distance": 0.5568000078201294,
     "rssi": -30.494251251220703, "nsd": -88.73271179199219, "beam_valid": true},
    {"id": 1, "velocity": -1.4719001228513662e-05, "distance": 0.5663999915122986,
     "rssi": -31.095735549926758, "nsd": -89.5116958618164, "beam_valid": true},
    {"id": 2, "velocity": 2.7863150535267778e-05, "distance": 0.537600040435791,
     "rssi": -27.180519104003906, "nsd": -96.98075103759766, "beam_valid": true},
    {"id": 3, "velocity": 1.9419496311456896e-05, "distance": 0.5472000241279602,
     "rssi": -28.006759643554688, "nsd": -88.32147216796875, "beam_valid": true}
  ],
  "velocity_valid": true,
  "status": 0,
  "tracking_mode": "bottom",
  "format": "json_v3.2",
  "type": "velocity",
  "time_of_validity": 1638191471563017,
  "time_of_transmission": 1638191471752336
}"""

DEAD_RECKONING = """{
  "ts": 49056.809,
  "x": 12.43563613697886467,
  "y": 64.617631152402609587,
  "z": 1.767641898933798075,
  "std": 0.001959984190762043,
  "roll": 0.6173566579818726,
  "pitch": 0.6173566579818726,
  "yaw": 0.6173566579818726,
  "type": "position_local",
  "status": 0,
  "format": "json_v3.1"
}"""

RESET_RESPONSE = """{"response_to":"reset_dead_reckoning","success": true,"error_message": "","result": null,
"format": "json_v3.1","type": "response"}"""

CALIBRATE_RESPONSE = """{"response_to": "calibrate_gyro", "success": true, "error_message": "", "result": null,
"format": "json_v3.1", "type": "response"}"""

GET_CONFIG_RESPONSE = """{"response_to":"get_config","success":true,"error_message":"","result":{
"speed_of_sound":1475.00,"acoustic_enabled":true,"dark_mode_enabled":false,"mounting_rotation_offset":20.00,
"range_mode":"auto","periodic_cycling_enabled":true},"format":"json_v3.1","type":"response"}"""

SET_CONFIG_RESPONSE = """{"response_to": "set_config", "success": true, "error_message": "", "result" :null,
"format": "json_v3.1", "type": "response"}"""

#: Lock lost, as the serial examples show it: velocities 0, altitude -1 (docs dvl-serial-protocol.md).
LOCK_LOST = (
    '{"time": 250.1, "vx": 0.0, "vy": 0.0, "vz": 0.0, "fom": 2.5, "covariance": [[0,0,0],[0,0,0],[0,0,0]],'
    ' "altitude": -1.0, "transducers": [], "velocity_valid": false, "status": 0, "format": "json_v3.2",'
    ' "type": "velocity", "time_of_validity": 1638191471863017, "time_of_transmission": 1638191471952336}'
)


def one_line(text: str) -> bytes:
    """The report as the DVL sends it: one line of compact JSON."""
    import json

    return (json.dumps(json.loads(text), separators=(",", ":")) + "\n").encode()
