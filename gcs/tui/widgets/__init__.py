"""Widgets of the ground station: plots, status bar, log pane."""
