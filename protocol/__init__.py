"""The pure part of the link shared by the vehicle and the ground station: no sockets, no files."""
