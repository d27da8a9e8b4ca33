"""The text template of the class names (``--template``, e.g. ``'a photo of a {}.'``): the one rule of what a
template is, apart from CLIP so that the options that hold one (``EvalConfig``) import no torch.

A template is filled with one class name by ``str.format``, so it must hold exactly one replacement field and that
field must take the name as it is: ``{}`` (or ``{0}``), optionally with a conversion or format spec that a string
takes (``{!r}``, ``{:>12}``). Literal braces are doubled (``{{`` and ``}}``). Everything else (an unbalanced brace,
a named or indexed field, two fields, none) is one line naming the template. :func:`check_template` runs where the
options are validated (``EvalConfig.validate``) and :func:`fill_template` where a text is made, so every command and
the viewer refuse the same templates, before any work.
"""

from __future__ import annotations

from string import Formatter
from typing import Optional

from nvsmask3d.console import UserInputError

EXAMPLE = "a photo of a {}."
"""The template the messages show."""


def template_problem(template: str) -> Optional[str]:
    """Why ``str.format`` cannot fill ``template`` with one class name, in words; None when it can."""
    try:
        fields = [(name, spec, conversion) for _, name, spec, conversion in Formatter().parse(template)
                  if name is not None]
    except ValueError as err:  # "Single '}' encountered", "unmatched '{'"
        return f"unbalanced braces ({err}; write {{{{ or }}}} for a literal brace)"
    if not fields:
        return "no {} where the class name goes"
    if len(fields) > 1:
        return f"{len(fields)} fields, but one class name fills it"
    name = fields[0][0]
    if name not in ("", "0"):
        return f"the field {{{name}}} takes no class name (the name fills a plain {{}})"
    try:
        template.format("chair")
    except (ValueError, IndexError, KeyError, AttributeError, TypeError) as err:  # a spec a string cannot take
        return f"str.format cannot fill it with a name ({type(err).__name__}: {err})"
    return None


def check_template(template: Optional[str]) -> None:
    """Nothing when ``template`` is None (the bare names) or fills with one name; else one
    :class:`~nvsmask3d.console.UserInputError` line naming it and why."""
    if template is None:
        return
    problem = template_problem(template)
    if problem is not None:
        raise UserInputError(f"--template {template!r}: {problem}; a template holds exactly one {{}} where the class "
                             f"name goes, e.g. {EXAMPLE!r}")


def fill_template(template: Optional[str], text: str) -> str:
    """``template`` filled with ``text`` (:func:`check_template` first), or ``text`` when there is no template."""
    if template is None:
        return text
    check_template(template)
    return template.format(text)
