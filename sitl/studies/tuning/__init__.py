"""Fair tuning: a controller's gains optimised over campaign runs under one chatter budget
and robustness constraints (docs/tuning.md)."""
