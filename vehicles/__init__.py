"""MAVLink vehicles: links, autopilot flavours, frames (the only place with NED), state.

Knows nothing of STL. MAVLink 2 is selected before pymavlink is imported anywhere below.
"""

import os

os.environ.setdefault("MAVLINK20", "1")
