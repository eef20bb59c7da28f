"""MkDocs hook: pages written on another branch, stood in for until they are merged.

``docs/real-robot.md`` is written on main; the navigation and the tutorials link to it. On a
branch that does not have it yet, this hook adds a one-paragraph stand-in page so that
``mkdocs build --strict`` checks every other link. Once the real page exists, the hook does
nothing (and can be deleted).
"""

from __future__ import annotations

from mkdocs.structure.files import File, Files

PENDING: dict[str, str] = {
    "real-robot.md": (
        "# The real robot\n\n"
        "This page (where the values of the `real-robot` scenario come from, and what each "
        "non-ideality costs) is not part of this build. The scenario's sections and keys are "
        "documented in [Real-robot scenario sections](tutorials/real-robot-sections.md).\n"
    ),
}


def on_files(files: Files, config) -> Files:
    """Add a stand-in for each pending page that the docs directory does not have."""
    for src_uri, content in PENDING.items():
        if files.get_file_from_path(src_uri) is None:
            files.append(File.generated(config, src_uri, content=content))
    return files
