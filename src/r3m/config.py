"""Frozen dataclass configs and the CLI built from them.

A config is a frozen dataclass whose fields each carry a docstring (the string literal right
below the field, as Sphinx reads it) and whose ``__post_init__`` validates values with a
``ValueError`` naming the field. :func:`add_config_arguments` turns such a class into
``argparse`` options (``--field-name``, help text from the docstring), and
:func:`config_from_args` builds the config back, so the CLI and the library share one
definition.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import functools
import inspect
import json
import math
import os
import stat
import textwrap
import types
import typing
from typing import Any, TypeVar

import yaml

from r3m.errors import InputError

__all__ = [
    "EXIT_INTERRUPTED",
    "EXIT_TERMINATED",
    "CarriesParsed",
    "UsageError",
    "add_config_arguments",
    "add_config_file",
    "add_overwrite",
    "apply_config_file",
    "carry",
    "check_booleans",
    "check_count_flag",
    "check_finite",
    "check_positive_floats",
    "check_positive_ints",
    "check_row",
    "check_seed",
    "config_from_args",
    "field_docs",
    "is_number",
    "read_yaml",
]

C = TypeVar("C")

EXIT_INTERRUPTED = 130
"""Exit code of a command stopped by Ctrl-C (128 + SIGINT, as shells report it)."""

EXIT_TERMINATED = 143
"""Exit code of a command stopped by SIGTERM (128 + SIGTERM)."""

DISPLAY_ONLY = ("progress", "tensorboard", "wandb")
"""Config fields that do not change a run's results: left out of a sweep run's key and of
the comparison a resume makes with the run's saved config."""


class _UniqueKeyLoader(yaml.SafeLoader):  # type: ignore[misc]  # PyYAML ships no types
    """YAML's safe loader that refuses a mapping naming a key twice (the safe loader keeps
    the last silently: which one did the author mean?)."""


def _unique_mapping(loader: yaml.SafeLoader, node: yaml.MappingNode) -> dict[Any, Any]:
    seen: dict[Any, int] = {}
    for key_node, _ in node.value:
        if key_node.tag == "tag:yaml.org,2002:merge":  # <<: *anchor, which keys may override
            continue
        key = loader.construct_object(key_node, deep=True)
        if key in seen:
            raise yaml.constructor.ConstructorError(
                None,
                None,
                f"duplicate key {key!r} (first on line {seen[key]})",
                key_node.start_mark,
            )
        seen[key] = key_node.start_mark.line + 1
    return dict(loader.construct_mapping(node, deep=True))


_UniqueKeyLoader.add_constructor(
    yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG,
    _unique_mapping,
)


def read_yaml(text: str) -> Any:
    """``text`` as YAML with the safe loader, a key named twice in a mapping refused."""
    return yaml.load(text, Loader=_UniqueKeyLoader)


def carry(config: CarriesParsed, name: str, value: object) -> None:
    """Attach to a frozen config, in its ``__post_init__``, an object parsed from its fields
    (a noise model, a configured loss), so downstream code uses it instead of parsing again.

    Not a dataclass field: not saved in config.json, not hashed into a sweep key, not
    compared; ``dataclasses.replace`` builds a new config, which parses its own.
    """
    object.__setattr__(config, name, value)


class CarriesParsed:
    """Base of the configs that :func:`carry` parsed objects: such a config is pickled as
    its fields alone and rebuilt from them (validated again, in the process that loads it),
    since what it carries may hold closures that cannot be pickled."""

    def __reduce__(self) -> tuple[Any, ...]:
        fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.init}  # type: ignore[arg-type]
        return (_rebuild, (type(self), fields))


def _rebuild(cls: type[C], fields: dict[str, Any]) -> C:
    return cls(**fields)


class UsageError(InputError):
    """Bad command-line input that argparse itself cannot see (exit code 2)."""


MAX_INT = 2**53
"""The largest count a config field takes: exact as a float and as a 64-bit integer, so numpy,
torch and gymnasium never overflow on one."""


def check_positive_ints(obj: object, names: tuple[str, ...]) -> None:
    """Each named field of ``obj`` is an integer in [1, :data:`MAX_INT`] (not a bool)."""
    for name in names:
        value = getattr(obj, name)
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise InputError(f"{name} must be a positive integer, got {value!r}")
        if value > MAX_INT:
            raise InputError(f"{name} must be at most 2**53 = {MAX_INT}, got {value}")


def check_positive_floats(obj: object, names: tuple[str, ...]) -> None:
    """Each named field of ``obj`` is a finite number > 0."""
    for name in names:
        value = getattr(obj, name)
        if not (is_number(value) and math.isfinite(value) and value > 0):
            raise InputError(f"{name} must be a finite number > 0, got {value!r}")


def is_number(value: object) -> bool:
    """An int or float, not a bool."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


_KINDS: dict[str, Any] = {
    "int": lambda v: isinstance(v, int) and not isinstance(v, bool),
    "number": is_number,
    "str": lambda v: isinstance(v, str),
    "bool": lambda v: isinstance(v, bool),
    "null": lambda v: v is None,
    "list": lambda v: isinstance(v, list),
}
"""The JSON kinds a results row's fields are checked against (:func:`check_row`)."""


def check_row(
    row: object,
    where: str,
    schema: dict[str, tuple[str, ...]],
    others: tuple[str, ...] = ("number", "bool", "null"),
) -> dict[str, Any]:
    """``row`` as a dict when it is a JSON object whose fields in ``schema`` are present and
    of one of their kinds (``int``, ``number``, ``str``, ``bool``, ``null``), and whose other
    fields (measures) are of one of ``others``: what r3m reads back from a results file it
    wrote.

    Raises:
        InputError: ``where: field 'name' must be KIND or KIND, got VALUE``.
    """
    if not isinstance(row, dict):
        raise InputError(f"{where}: not a results row (a JSON object)")
    for name in schema:
        if name not in row:
            raise InputError(f"{where}: no field {name!r} (a row has {', '.join(schema)})")
    for name, value in row.items():
        kinds = schema.get(name, others)
        if not any(_KINDS[kind](value) for kind in kinds):
            shown = json.dumps(value, default=str)
            raise InputError(
                f"{where}: field {name!r} must be {' or '.join(kinds)}, got "
                f"{shown[:40]}{'...' if len(shown) > 40 else ''}"
            )
    return row


def check_finite(obj: object, names: tuple[str, ...], low: float | None = None) -> None:
    """Each named field of ``obj`` is a finite number, ``>= low`` when given."""
    for name in names:
        value = getattr(obj, name)
        if not (is_number(value) and math.isfinite(value)):
            raise InputError(f"{name} must be a finite number, got {value!r}")
        if low is not None and value < low:
            raise InputError(f"{name} must be >= {low:g}, got {value!r}")


def check_booleans(obj: object, names: tuple[str, ...]) -> None:
    """Each named field of ``obj`` is True or False."""
    for name in names:
        value = getattr(obj, name)
        if not isinstance(value, bool):
            raise InputError(f"{name} must be true or false, got {value!r}")


MAX_SEED = 2**32 - 1
"""The largest seed: what numpy's legacy seeding (``np.random.seed``, which SB3 and gymnasium
call) accepts."""


def check_seed(obj: object, names: tuple[str, ...] = ("seed",)) -> None:
    """Each named field of ``obj`` is an integer seed in [0, :data:`MAX_SEED`]."""
    for name in names:
        value = getattr(obj, name)
        if not isinstance(value, int) or isinstance(value, bool) or value < 0:
            raise InputError(f"{name} must be an integer >= 0, got {value!r}")
        if value > MAX_SEED:
            raise InputError(f"{name} must be at most 2**32 - 1 = {MAX_SEED}, got {value}")


def check_device(obj: object) -> None:
    """``obj.device`` is ``"cpu"`` or ``"cuda"``.

    Raises:
        InputError: naming the value and the choices.
    """
    device = getattr(obj, "device", None)
    if device not in ("cpu", "cuda"):
        raise InputError(f"device must be 'cpu' or 'cuda', got {device!r}")


MAX_SEEDS = 10_000
"""The most seeds (repetitions) one bench or bandit run takes: its cells are listed before
any runs."""

MAX_COUNT = 1024
"""The most processes or threads a count flag may ask for (more is a typo, and would hang
the machine)."""


def check_count_flag(flag: str, value: int | None) -> None:
    """A command-line count (``--workers``, ``--threads``, ...) is None (its default) or in
    [1, :data:`MAX_COUNT`].

    Raises:
        UsageError: ``--flag must be >= 1, got value`` or ``... at most 1024``.
    """
    if value is not None and value < 1:
        raise UsageError(f"{flag} must be >= 1, got {value}")
    if value is not None and value > MAX_COUNT:
        raise UsageError(f"{flag} must be at most {MAX_COUNT}, got {value}")


def add_overwrite(parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """``--overwrite``: write into an --out folder that is not this command's output."""
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="write into an existing --out folder that is not this command's output; r3m "
        "never replaces or removes files it did not write",
    )


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """Attribute docstrings of a dataclass: ``{field: first paragraph of its docstring}``."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            source = textwrap.dedent(inspect.getsource(klass))
        except (OSError, TypeError):
            continue
        body = ast.parse(source).body[0]
        assert isinstance(body, ast.ClassDef)
        for node, following in zip(body.body, body.body[1:], strict=False):
            if (
                isinstance(node, ast.AnnAssign)
                and isinstance(node.target, ast.Name)
                and isinstance(following, ast.Expr)
                and isinstance(following.value, ast.Constant)
                and isinstance(following.value.value, str)
            ):
                text = inspect.cleandoc(following.value.value).split("\n\n")[0]
                docs[node.target.id] = " ".join(text.split())
    return docs


def _scalar_type(annotation: Any) -> tuple[Any, bool]:
    """The argparse type of an annotation and whether None is allowed."""
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        return _scalar_type(args[0])[0], True
    return annotation, False


def _dest(name: str, prefix: str = "") -> str:
    """The argparse destination of a config field (``ppo_n_steps`` for ``n_steps`` under the
    prefix ``ppo``, whose flag is ``--ppo-n-steps``)."""
    return f"{prefix}_{name}" if prefix else name


def add_config_arguments(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    cls: type,
    skip: tuple[str, ...] = (),
    prefix: str = "",
) -> None:
    """Add one ``--option`` per field of the dataclass ``cls`` (defaults from the class).

    Booleans become ``--flag/--no-flag``; tuples take several values; ``Literal`` fields
    list their choices. With ``prefix="ppo"`` a field ``n_steps`` becomes ``--ppo-n-steps``
    (for a nested config; read it back with the same prefix).
    """
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    for field in dataclasses.fields(cls):
        if field.name in skip or not field.init:
            continue
        dest = _dest(field.name, prefix)
        flag = "--" + dest.replace("_", "-")
        default = (
            field.default
            if field.default is not dataclasses.MISSING
            else field.default_factory()
            if field.default_factory is not dataclasses.MISSING
            else None
        )
        kind, optional = _scalar_type(hints[field.name])
        help_text = docs.get(field.name, "")
        help_text += " (default: %(default)s)"
        kwargs: dict[str, Any] = {"default": default, "help": help_text, "dest": dest}
        if kind is bool:
            kwargs["action"] = argparse.BooleanOptionalAction
        elif typing.get_origin(kind) is typing.Literal:
            kwargs["choices"] = list(typing.get_args(kind))
        elif typing.get_origin(kind) is tuple:
            element = typing.get_args(kind)[0]
            kwargs.update(nargs="+", type=element)
        elif kind in (int, float, str):
            kwargs["type"] = kind
        if optional and "type" in kwargs:
            base = kwargs["type"]
            kwargs["type"] = lambda text, base=base: None if text.lower() == "none" else base(text)
        words = _literal_words(hints[field.name])
        if words and kind in (int, float):  # e.g. float | Literal["auto"]: --lam 0.7 or auto
            kwargs["type"] = lambda text, kind=kind, words=words: (
                text if text in words else kind(text)
            )
            kwargs.pop("choices", None)
        parser.add_argument(flag, **kwargs)


def _literal_words(annotation: Any) -> tuple[str, ...]:
    """The strings of ``Literal`` members of a union annotation (``float | Literal["auto"]``)."""
    if typing.get_origin(annotation) not in (typing.Union, types.UnionType):
        return ()
    return tuple(
        value
        for arg in typing.get_args(annotation)
        if typing.get_origin(arg) is typing.Literal
        for value in typing.get_args(arg)
        if isinstance(value, str)
    )


def config_from_args(
    cls: type[C], namespace: argparse.Namespace, prefix: str = "", **overrides: Any
) -> C:
    """Build ``cls`` from parsed arguments (tuples restored), then apply ``overrides``."""
    values: dict[str, Any] = {}
    for field in dataclasses.fields(cls):  # type: ignore[arg-type]
        if not field.init:
            continue
        dest = _dest(field.name, prefix)
        if hasattr(namespace, dest):
            value = getattr(namespace, dest)
            values[field.name] = tuple(value) if isinstance(value, list) else value
    values.update(overrides)
    return cls(**values)


MAX_CONFIG_BYTES = 1 << 20
"""The largest ``--config`` file read (a run's config.json is about 1 KB)."""

CONFIG_FILE_HELP = (
    "start from FILE, a YAML mapping or a run's own config.json: its fields are this "
    "command's defaults, and flags given on the command line override them"
)


def add_config_file(
    parser: argparse.ArgumentParser,
    *configs: tuple[type, str],
    skip: tuple[str, ...] = (),
    fixed: dict[str, Any] | None = None,
    flat: tuple[str, ...] = (),
) -> None:
    """Add ``--config FILE`` to a run-starting command whose flags come from ``configs``
    (each a dataclass and the prefix :func:`add_config_arguments` gave it; a nested config
    is a mapping under its prefix in the file). ``fixed`` fields are set by the command
    itself (``oracle`` by ``control oracle``): a file may repeat them, not change them. A
    prefix in ``flat`` nests its fields in the file (``settings.lr`` of an ``lm dpo`` run's
    run.json) while their flags carry no prefix (``--lr``).
    :func:`apply_config_file` reads the file once the command line is parsed."""
    fields: dict[str, str] = {}
    for cls, prefix in configs:
        for field in dataclasses.fields(cls):
            if field.init and field.name not in skip:
                key = f"{prefix}.{field.name}" if prefix else field.name
                fields[key] = _dest(field.name, "" if prefix in flat else prefix)
    parser.add_argument("--config", type=str, default=None, dest="config_file", metavar="FILE",
                        help=CONFIG_FILE_HELP)  # fmt: skip
    required = []
    for action in parser._actions:  # argparse has no public list of a parser's options
        if action.required and action.dest in fields.values():
            action.required = False  # the file may give it: apply_config_file checks it
            action.help = f"{action.help} (required unless --config gives it)"
            required.append((action.dest, "/".join(action.option_strings)))
    parser.set_defaults(config_parser=parser, config_fields=fields, config_fixed=fixed or {},
                        config_required=tuple(required))  # fmt: skip


def apply_config_file(
    parser: argparse.ArgumentParser, argv: list[str], args: argparse.Namespace
) -> argparse.Namespace:
    """``args`` again, parsed with ``--config FILE``'s fields as the command's defaults, so
    that a flag on the command line wins over the file (unchanged without ``--config``).

    Raises:
        InputError: for a missing or unreadable file, one that is not a mapping, or a key
            that is not a field of the command's config (one line naming the file and key).
    """
    if not hasattr(args, "config_parser"):  # a command without --config
        return args
    path = args.config_file
    if path is None:
        _check_required(args)
        return args
    try:
        # opened without blocking (a FIFO waits for a writer) and checked before reading
        descriptor = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
        with open(descriptor, "rb") as handle:
            info = os.fstat(handle.fileno())
            if not stat.S_ISREG(info.st_mode):  # a FIFO or /dev/zero would never end
                raise InputError(f"--config {path}: not a regular file")
            if info.st_size > MAX_CONFIG_BYTES:
                raise InputError(f"--config {path}: {info.st_size} bytes; a config file holds "
                                 f"at most {MAX_CONFIG_BYTES}")  # fmt: skip
            text = handle.read(MAX_CONFIG_BYTES + 1).decode("utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"--config {path}: cannot read it ({err})") from None
    try:
        data = read_yaml(text)  # JSON is YAML: a run's config.json reads the same way
    except yaml.YAMLError as err:
        raise InputError(f"--config {path}: not YAML or JSON ({err})") from None  # main folds it
    if not isinstance(data, dict):
        raise InputError(f"--config {path}: must hold a mapping of config fields")
    fields: dict[str, str] = args.config_fields
    fixed: dict[str, Any] = args.config_fixed
    defaults: dict[str, Any] = {}
    for key, value in _flatten(data):
        if key == "_type":
            continue
        if key in fixed:
            if value != fixed[key]:
                raise InputError(f"--config {path}: {key} is {value!r}; this command runs "
                                 f"{key} {fixed[key]!r}")  # fmt: skip
            continue
        if key not in fields:
            raise InputError(f"--config {path}: unknown field {key!r}; valid: "
                             + ", ".join(sorted(fields)))  # fmt: skip
        defaults[fields[key]] = value
    sub: argparse.ArgumentParser = args.config_parser
    for action in sub._actions:
        value = defaults.get(action.dest)
        if isinstance(value, str) and callable(action.type):  # argparse would convert it
            try:
                defaults[action.dest] = action.type(value)
            except (TypeError, ValueError, argparse.ArgumentTypeError):
                name = next(k for k, d in fields.items() if d == action.dest)
                kind = {int: "an integer", float: "a number"}.get(action.type, "a valid value")  # type: ignore[call-overload]
                raise InputError(f"--config {path}: {name} {value!r} is not {kind}") from None
    sub.set_defaults(**defaults)
    reparsed = parser.parse_args(argv)
    for name, value in vars(args).items():
        if not hasattr(reparsed, name):
            setattr(reparsed, name, value)
    _check_required(reparsed)
    return reparsed


def _check_required(args: argparse.Namespace) -> None:
    missing = [flag for dest, flag in args.config_required if getattr(args, dest) is None]
    if missing:  # argparse's own words, as when --config did not exist
        args.config_parser.error("the following arguments are required: " + ", ".join(missing))


def _flatten(data: dict[Any, Any], prefix: str = "") -> list[tuple[str, Any]]:
    items: list[tuple[str, Any]] = []
    for key, value in data.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            items.extend(_flatten(value, f"{name}."))
        else:
            items.append((name, value))
    return items
