"""The numerical core stays pure: importing it loads no web, database or settings code."""

import subprocess
import sys


def test_core_imports_no_web_database_or_settings() -> None:
    code = (
        "import sys, pkgutil, importlib, app.core\n"
        "for m in pkgutil.iter_modules(app.core.__path__):\n"
        "    importlib.import_module('app.core.' + m.name)\n"
        "bad = [m for m in ('fastapi', 'sqlalchemy', 'pydantic', 'starlette', 'app.settings',"
        " 'app.db', 'app.api', 'app.services', 'matplotlib') if m in sys.modules]\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"app.core pulled in: {out.stdout.strip()}"
