"""The environment of the rig's own child processes (``hil rig``'s nodes, the figure worker).

They run with ``python -P``: the working directory is not put first on their ``sys.path``,
where a user's own ``dbc/``, ``experiments/`` or ``host/`` folder would stand in for the rig's
packages. So the directory this process imported the rig from goes on ``PYTHONPATH``, unless
it is an installed copy's (the child finds that one itself): an editable install or a source
checkout run with ``PYTHONPATH`` work as a regular install does.
"""

from __future__ import annotations

import os
import site
from pathlib import Path


def child_env(extra: dict[str, str] | None = None) -> dict[str, str]:
    """This process's environment for a ``-P`` child, with ``extra`` on top."""
    import hil
    root = Path(hil.__file__).resolve().parents[1]
    env = {**os.environ, **(extra or {})}
    installed = {Path(p).resolve() for p in [*site.getsitepackages(), site.getusersitepackages()]}
    if root not in installed:
        env["PYTHONPATH"] = os.pathsep.join([str(root), *filter(None, [env.get("PYTHONPATH")])])
    return env
