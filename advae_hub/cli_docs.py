"""The CLI reference in Markdown, generated from the draccus config dataclasses of ``advae_hub.cli``.

Every ``advae-hub`` command parses its arguments into a config dataclass (``advae_hub.cli.COMMANDS``). This
module renders, for each command, its one-line help, the config class, the older argparse spellings that
``legacy_args`` rewrites, and a table of every field (nested groups such as ``head.*`` or ``policy.*``
flattened to their dotted names) with its type, its default and its help. The help of a field is taken from
its config's docstring: the Google-style ``Attributes:`` (or ``Args:``) section, one ``name: text`` entry per
field (``a / b: text`` documents several), or, for the small configs of ``advae_hub.cli`` that have no such
section, the ``name: text`` sentences of the docstring. ``advae-hub COMMAND --help`` prints the same help
beside each ``--field`` (``apply_field_help``, which ``advae_hub.cli`` runs on the parser draccus builds).

``python -m advae_hub.cli_docs`` (or ``scripts/gen_cli_docs.py``) prints the reference; the docs site inserts
it into ``docs/cli.md`` at build time (``docs/_hooks.py``).
"""

from __future__ import annotations

import dataclasses
import inspect
import re
import textwrap
import typing
from collections.abc import Iterator

# ``Attributes:``, ``Args:``, ``Relation pathway:``, ``Pixels-only baseline (object_selection none):``
_SECTION = re.compile(r"^\s*([A-Z][^:]{0,120}):\s*$")
_ENTRY = re.compile(r"^(?P<names>[A-Za-z_][\w.]*(?:\s*(?:/|,)\s*[A-Za-z_][\w.]*)*)\s*(?:\([^)]*\))?:\s*(?P<text>.*)$")


def _markdown(text: str) -> str:
    """RST inline literals (``x``) as Markdown code spans, on one line."""
    text = " ".join(text.split())
    return re.sub(r"``(.+?)``", r"`\1`", text)


def _section_docs(doc: str) -> dict[str, str]:
    """``{field: help}`` from the ``Attributes:`` / ``Args:`` sections of a Google-style docstring."""
    out: dict[str, str] = {}
    lines = doc.splitlines()
    i = 0
    while i < len(lines):
        if not _SECTION.match(lines[i]):
            i += 1
            continue
        base = len(lines[i]) - len(lines[i].lstrip())
        i += 1
        first = next((ln for ln in lines[i:] if ln.strip()), "")
        if first and len(first) - len(first.lstrip()) <= base:  # entries flush with the header (``"""Attributes:``)
            base = len(first) - len(first.lstrip()) - 1
        entry_indent, names, text = None, [], []
        while i < len(lines):
            line = lines[i]
            indent = len(line) - len(line.lstrip())
            if line.strip() and indent <= base:
                break  # the section ended
            if line.strip():
                m = _ENTRY.match(line.strip())
                if m and (entry_indent is None or indent <= entry_indent):
                    carried = ""
                    tail = re.search(r"(?:^|\s)((?:[A-Za-z_]\w*\s*/\s*)+)$", text[-1]) if text else None
                    if tail:  # ``a /`` at the end of a line: ``a / b: text`` wrapped before ``b``
                        carried, text[-1] = tail[1], text[-1][: tail.start(1)].rstrip()
                    for n in names:
                        out.setdefault(n, " ".join(text))
                    entry_indent = indent
                    names = [n.strip() for n in re.split(r"[/,]", carried + m["names"])]
                    text = [m["text"]]
                else:
                    text.append(line.strip())
            i += 1
        for n in names:
            out.setdefault(n, " ".join(text))
    return out


def _sentence_docs(doc: str, fields: list[str]) -> dict[str, str]:
    """``{field: help}`` from a docstring written as ``name: text. a / b: text.`` (the small CLI configs)."""
    names = "|".join(re.escape(f) for f in sorted(fields, key=len, reverse=True))
    if not names:
        return {}
    flat = " ".join(doc.split())
    marks = list(re.finditer(rf"(?:(?<=^)|(?<=[\s.]))((?:{names})(?:\s*/\s*(?:{names}))*):\s", flat))
    out = {}
    for k, m in enumerate(marks):
        end = marks[k + 1].start() if k + 1 < len(marks) else len(flat)
        for name in m[1].split("/"):
            out.setdefault(name.strip(), flat[m.end() : end].strip())
    return out


def field_help(cls: type, inherited: bool = True) -> dict[str, str]:
    """The help text of each field of dataclass ``cls``, from its docstring and (``inherited``) its dataclass
    bases' docstrings. ``advae-hub COMMAND --help`` prints the config class's own docstring only."""
    fields = [f.name for f in dataclasses.fields(cls)]
    out: dict[str, str] = {}
    for klass in cls.__mro__ if inherited else (cls,):
        doc = inspect.cleandoc(klass.__dict__.get("__doc__") or "") if dataclasses.is_dataclass(klass) else ""
        if not doc:
            continue
        found = _section_docs(doc)
        # Fields a docstring documents in running text, beside or instead of its sections.
        for name, text in _sentence_docs(doc, fields).items():
            found.setdefault(name, text)
        for name, text in found.items():
            out.setdefault(name, text)
    return {f: _markdown(out[f]) for f in fields if out.get(f)}


def summary(cls: type) -> str:
    """The first paragraph of a config's docstring unless it is the field list itself."""
    doc = inspect.cleandoc(cls.__dict__.get("__doc__") or "")
    first = doc.split("\n\n")[0]
    if not first or _SECTION.match(first.splitlines()[0]) or first.startswith(cls.__name__ + "("):
        return ""
    fields = [f.name for f in dataclasses.fields(cls)]
    if re.match(rf"^({'|'.join(map(re.escape, fields))}):", first):
        return ""  # the docstring is the fields' help (the small CLI configs)
    return _markdown(first)


def _type_name(tp) -> str:
    if tp is type(None):
        return "None"
    if isinstance(tp, type) and not typing.get_args(tp):
        return tp.__name__
    text = str(tp).replace("typing.", "")
    text = re.sub(r"<class '([\w.]+)'>", lambda m: m[1].rsplit(".", 1)[-1], text)
    return re.sub(r"\b(?:[a-z_]\w*\.)+([A-Z]\w*)", r"\1", text)  # module paths off class names


def _default(f: dataclasses.Field):
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING


def _hints(cls: type) -> dict:
    try:
        return typing.get_type_hints(cls)
    except Exception:  # an annotation that does not resolve: show it as written
        return {f.name: f.type for f in dataclasses.fields(cls)}


@dataclasses.dataclass(frozen=True)
class FieldDoc:
    """One settable field of a command: ``--name=value`` (``name`` dotted inside groups); ``group``: the config
    class of a nested group (default ``"(group)"``), None for a plain field."""

    name: str
    type: str
    default: str
    help: str
    group: type | None = dataclasses.field(default=None, repr=False, compare=False)


def iter_fields(cls: type, prefix: str = "") -> Iterator[FieldDoc]:
    """Every field of config ``cls``, nested dataclass groups flattened to dotted names (``head.lr``)."""
    hints, helps = _hints(cls), field_help(cls)
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        tp = hints.get(f.name, f.type)
        default = _default(f)
        if dataclasses.is_dataclass(default) or (isinstance(tp, type) and dataclasses.is_dataclass(tp)):
            group = type(default) if dataclasses.is_dataclass(default) else tp
            yield FieldDoc(prefix + f.name, group.__name__, "(group)", helps.get(f.name, summary(group)), group)
            yield from iter_fields(group, prefix + f.name + ".")
            continue
        if default is dataclasses.MISSING:
            shown = "required"
        else:
            shown = repr(default)
            if len(shown) > 60:
                shown = shown[:57] + "..."
        yield FieldDoc(prefix + f.name, _type_name(tp), shown, helps.get(f.name, ""))


GROUP_FILE_HELP = "A YAML or JSON file of the whole group."
_GROUP_TITLE = re.compile(r"\['(?P<dest>[^']+)'\]$")  # draccus titles a nested group ``FitConfig ['head']``


def _fill(text: str, width: int = 96) -> str | None:
    """``text`` wrapped for argparse's raw descriptions; None (no description, no blank line) when empty."""
    lines = textwrap.wrap(" ".join(text.split()), width, break_on_hyphens=False, break_long_words=False)
    return "\n".join(lines) or None


def help_formatter(base: type) -> type:
    """``base`` (draccus's argparse formatter) wrapping help at spaces only, so that ``--policy.act_sees_images``
    or ``pixels-only`` stays in one piece."""

    class HelpFormatter(base):
        def _split_lines(self, text, width):
            return textwrap.wrap(" ".join(text.split()), width, break_on_hyphens=False, break_long_words=False)

    return HelpFormatter


def apply_field_help(parser, cls: type) -> None:
    """Give the argparse ``parser`` that draccus built for config ``cls`` the help of ``iter_fields``.

    draccus reads a field's help from the comments and the string literal beside the field in the source, not
    from the ``Attributes:`` section that documents it. This sets every ``--field`` (dotted in groups) to its
    docstring entry, or to ``see --other.`` where that text was already printed for another field (``a / b:
    text`` entries, a group whose class extends another's); lists each group's ``--group FILE`` option in the
    group, under the group class's summary; and drops the duplicate ``--group`` entries that draccus registers
    twice (argparse keeps one of them).
    """
    docs = {f.name: f for f in iter_fields(cls)}
    live = {id(a) for a in parser._actions}
    for group in parser._action_groups:
        group._group_actions[:] = [a for a in group._group_actions if id(a) in live]
    for group in parser._action_groups:
        title = _GROUP_TITLE.search(group.title or "")
        doc = docs.get(title["dest"]) if title else None
        if group.title == cls.__qualname__:
            group.description = _fill(summary(cls))
        elif doc is not None and doc.group is not None:
            group.description = _fill(summary(doc.group))
            own = [a for a in parser._actions if a.dest == doc.name]  # ``--head FILE``: the whole group
            for other in parser._action_groups:
                other._group_actions[:] = [a for a in other._group_actions if a not in own]
            group._group_actions[:0] = own
    shown: dict[str, str] = {}
    for group in parser._action_groups:  # in the order --help prints them
        for action in group._group_actions:
            doc = docs.get(action.dest)
            if doc is None:
                continue
            text = doc.help
            if text in shown:
                text = f"see --{shown[text]}."
            elif text:
                shown[text] = doc.name
            if doc.group is not None:
                text = f"{text} {GROUP_FILE_HELP}".strip()
            action.help = text.replace("%", "%%") if text else " "  # argparse %-formats the help


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _legacy(cmd) -> list[str]:
    parts = []
    if cmd.positional:
        parts.append("positional " + ", ".join(f"`{p.upper()}` (`--{p}`)" for p in cmd.positional))
    for old, new in cmd.renames.items():
        parts.append(f"`--{old.replace('_', '-')}` = `--{new}`")
    for flag, means in cmd.flags.items():
        parts.append(f"`--{flag.replace('_', '-')}` = `{' '.join(means)}`")
    if cmd.lists:
        parts.append("space-separated lists: " + ", ".join(f"`--{name.replace('_', '-')} A B`" for name in cmd.lists))
    return parts


def command_markdown(name: str, heading: str = "##") -> str:
    """The reference of one ``advae-hub`` command."""
    from .cli import COMMANDS

    cmd = COMMANDS[name]
    cls = cmd.config_class()
    lines = [f"{heading} `advae-hub {name}`", "", cmd.help[:1].upper() + cmd.help[1:] + ".", ""]
    lines.append(f"Config: `{cls.__module__}.{cls.__qualname__}`.")
    about = summary(cls)
    if about and about != "This command takes no arguments.":
        lines += ["", about]
    legacy = _legacy(cmd)
    if legacy:
        lines += ["", "Older spellings (rewritten by `legacy_args`): " + "; ".join(legacy) + "."]
    fields = list(iter_fields(cls))
    if not fields:
        lines += ["", "No arguments."]
    else:
        lines += ["", "| field | type | default | help |", "|---|---|---|---|"]
        for f in fields:
            default = f"`{f.default}`" if "|" not in f.default and "`" not in f.default else _cell(f.default)
            lines.append(f"| `--{f.name}` | {_cell(f.type)} | {default} | {_cell(f.help)} |")
    return "\n".join(lines) + "\n"


def cli_reference_markdown(heading: str = "##") -> str:
    """The reference of every ``advae-hub`` command, in ``COMMANDS`` order."""
    from .cli import COMMANDS

    index = ["| command | what |", "|---|---|"]
    index += [
        f"| [`{n}`](#advae-hub-{n.replace(' ', '-')}) | {c.help} |" for n, c in COMMANDS.items()
    ]  # ``study policy``
    body = [command_markdown(n, heading) for n in COMMANDS]
    return "\n".join(index) + "\n\n" + "\n".join(body)


if __name__ == "__main__":
    print(cli_reference_markdown())
