"""PROBLEM.md's file formats, with validation.

:mod:`.formats` reads and writes instances and solutions (JSON and ``.npz``,
atomic saves, routes <-> decision order); :mod:`.validation` checks them
against the problem's rules. Loading and saving both validate: nothing invalid
is read in or written out. This package re-exports the public API of both.
"""

from armata_jax.io.formats import (
    FORMATS,
    file_format,
    read_instances,
    read_solutions,
    areas_from_json,
    instance_from_json,
    instance_json,
    load_areas,
    load_instance,
    load_instances,
    load_solution_json,
    load_solutions,
    routes_to_solution,
    save_instance,
    save_instances,
    save_solution_json,
    save_solutions,
    solution_from_json,
    solution_json,
    solution_to_routes,
    stored_makespan,
)
from armata_jax.io.validation import (
    GEOMETRY_TOLERANCE,
    InvalidInputError,
    check_objective,
    validate_instances,
    validate_solutions,
)

__all__ = [
    "FORMATS",
    "file_format",
    "read_instances",
    "read_solutions",
    "GEOMETRY_TOLERANCE",
    "InvalidInputError",
    "areas_from_json",
    "instance_from_json",
    "instance_json",
    "solution_from_json",
    "solution_json",
    "load_areas",
    "load_instance",
    "save_instance",
    "load_instances",
    "save_instances",
    "load_solutions",
    "save_solutions",
    "load_solution_json",
    "save_solution_json",
    "solution_to_routes",
    "routes_to_solution",
    "stored_makespan",
    "check_objective",
    "validate_instances",
    "validate_solutions",
]
