"""Pure attitude control laws: no clock, no I/O, no logging. Stepped by the caller."""
