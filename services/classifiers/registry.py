"""Find classifiers through the ``dynobs.classifiers`` entry-point group.

The built-ins register there in ``pyproject.toml`` exactly as a third-party package would::

    [project.entry-points."dynobs.classifiers"]
    mymethod = "my_package.module:MyClassifier"
"""

from __future__ import annotations

from importlib.metadata import entry_points

from .base import Classifier

GROUP = "dynobs.classifiers"


def available() -> list[str]:
    """Names of every registered classifier, sorted."""
    return sorted(ep.name for ep in entry_points(group=GROUP))


def load(name: str) -> type[Classifier]:
    """The classifier class registered as `name`; ValueError naming the known ones if absent."""
    matches = [ep for ep in entry_points(group=GROUP) if ep.name == name]
    if not matches:
        known = ", ".join(available()) or "none"
        raise ValueError(f"unknown classifier {name!r}; registered: {known}")
    cls = matches[0].load()
    if not (isinstance(cls, type) and issubclass(cls, Classifier)):
        raise ValueError(f"entry point {name!r} ({matches[0].value}) is not a Classifier subclass")
    return cls


def create(name: str) -> Classifier:
    """A fresh instance of classifier `name` with its default (paper) configuration."""
    return load(name)()
