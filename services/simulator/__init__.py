"""The simulator service: :mod:`sim` stepped sample by sample and published over Zenoh."""
