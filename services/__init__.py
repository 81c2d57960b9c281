"""One subpackage per service: a pure ``core`` and a thin Zenoh ``node``."""
