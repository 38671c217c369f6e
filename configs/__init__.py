"""The example layouts and scenarios, installed as the package data ``skinframe.examples``
(see :data:`skinframe.lab.examples.CONFIGS`)."""
