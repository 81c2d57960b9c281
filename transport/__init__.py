"""Zenoh below the services: session profiles (:mod:`transport.config`) and the one session
helper with the queries every tool shares (:mod:`transport.session`).

Layers (design §2): ``protocol`` ← ``transport`` ← ``services`` ← ``deploy``/``bench``."""
