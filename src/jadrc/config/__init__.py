"""TOML specs -> validated objects.  ``spec`` dispatches each table to its parser: ``plant``,
``controller``, ``scenario`` here, ``[tune]`` to :mod:`jadrc.tune.config`, ``[sweep]`` to
:mod:`jadrc.sweep.config`, a ``[gyro]`` spec to :mod:`jadrc.apps.gyro.tune`."""

from .._schema import SpecError as SpecError
from .spec import Spec as Spec
from .spec import default_spec_text as default_spec_text
from .spec import describe_schema as describe_schema
from .spec import load_spec as load_spec
from .spec import parse_spec as parse_spec

__all__ = ["Spec", "SpecError", "load_spec", "parse_spec", "default_spec_text",
           "describe_schema"]
