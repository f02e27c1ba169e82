"""MkDocs hook: Sphinx cross-reference roles in docstrings shown as plain code in the API reference.

Many docstrings say :func:`~limbmodel.physics.rates.solve_rates` (Sphinx's reST roles), which mkdocstrings
renders as the role's name followed by the code. This hook drops the role and the ``~`` prefix's path, so the
page shows ``solve_rates``.
"""

from __future__ import annotations

import re

ROLE = re.compile(r":(?:func|class|meth|mod|data|attr|exc|obj|const):<code>(~?)([^<]*)</code>")


def _plain(match: re.Match) -> str:
    tilde, target = match.groups()
    return f"<code>{target.rsplit('.', 1)[-1] if tilde else target}</code>"


def on_page_content(html: str, page, config, files) -> str:
    """MkDocs event: rewrite every role in the page's HTML."""
    return ROLE.sub(_plain, html)
