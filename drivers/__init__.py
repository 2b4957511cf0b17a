"""Device interfaces (``base``) and the real cell's drivers: UR3e over RTDE, EPick over Modbus
RTU, D405 over pyrealsense2. Installed as ``ihvs.drivers``."""
