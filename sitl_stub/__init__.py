"""sitl_stub: a pure-Python multi-vehicle MAVLink 2 simulator.

It plays fixed-wing or multicopter vehicles over real MAVLink sockets, with
a hidden world of curved obstacles, a scanning range sensor, GPS noise and
injected link faults. It never imports `gcs`: it is an independent
implementation of the vehicle side, so a protocol bug in the ground station
cannot be hidden by the same bug here.

Conventions used across the package:

* Local frame: ENU metres about the world's ``home`` (x east, y north,
  altitude up, relative to home).
* Heading/yaw: radians, MAVLink/NED convention (0 = north, positive
  clockwise).  A heading ``h`` points along ENU ``(sin h, cos h)``.
* Beam angles are relative to the nose, positive clockwise (to the right),
  matching MAV_SENSOR_ROTATION_YAW_45 = 45 deg to the right.
* Time: simulated seconds (float) in physics and sensors; the protocol
  machines take whatever clock their caller gives them.
"""

__version__ = "0.1.0"
