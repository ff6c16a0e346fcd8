"""The rdcdrc flight controller: control laws, simulated airframe, SITL runner."""
