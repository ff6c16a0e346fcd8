"""Screens of the ground station: fly, parameters, replay, comparison, help, dialogs."""
