"""The workbench: the web page ``nrp serve`` answers at ``/``, and the API docs at ``/docs``, both
from files that ship in the package (``api/static/``; no CDN, so they work without internet).

The page (``static/index.html`` and the modules in ``static/js/``) walks through the service's
data in five steps -- the demonstration, why these tasks, grounding and program, the run in the
physics, and SPI optimisation (the seed's explainable optimisation wizard, 5.1.2) -- calling the
JSON endpoints of :mod:`nrp.api.server` with the API token the user gives it (kept in the
browser tab's ``sessionStorage``, sent as ``Authorization: Bearer``). The static files hold no
data, so they are open (:data:`nrp.api.server.OPEN_PREFIXES`).

Third-party files, each with its license beside it in ``static/vendor/``: Swagger UI
(Apache-2.0) for ``/docs``, plotly.js (MIT) for the page's plots.

::

    from nrp.api import workbench
    workbench.mount(app)                 # GET /, /static/..., /docs, /docs/oauth2-redirect
    workbench.examples()                 # [{"name": "hang_healingsalve_00", "group": "demos", ...}, ...]
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from fastapi import FastAPI
from fastapi.openapi.docs import get_swagger_ui_html, get_swagger_ui_oauth2_redirect_html
from fastapi.responses import FileResponse, HTMLResponse
from fastapi.staticfiles import StaticFiles

__all__ = ["EXAMPLES_DIR", "STATIC_DIR", "example_path", "examples", "mount"]

STATIC_DIR = Path(__file__).resolve().parent / "static"
#: The bundled demonstrations (``$NRP_EXAMPLES_DIR``, else the repository's ``examples/demos``).
EXAMPLES_DIR = Path(os.environ.get("NRP_EXAMPLES_DIR") or Path(__file__).resolve().parents[1] / "examples" / "demos")

_SWAGGER = "/static/vendor/swagger-ui"


def mount(app: FastAPI) -> None:
    """Add the page, its static files and the offline API docs to ``app``."""
    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")

    @app.get("/", include_in_schema=False)
    async def page() -> FileResponse:
        return FileResponse(STATIC_DIR / "index.html", media_type="text/html",
                            headers={"Cache-Control": "no-cache"})

    @app.get("/favicon.ico", include_in_schema=False)
    async def favicon() -> FileResponse:
        return FileResponse(STATIC_DIR / "favicon.svg", media_type="image/svg+xml")

    @app.get("/docs", include_in_schema=False)
    async def docs() -> HTMLResponse:
        return get_swagger_ui_html(openapi_url=app.openapi_url or "/openapi.json", title="nrp API",
                                   oauth2_redirect_url="/docs/oauth2-redirect",
                                   swagger_js_url=f"{_SWAGGER}/swagger-ui-bundle.js",
                                   swagger_css_url=f"{_SWAGGER}/swagger-ui.css",
                                   swagger_favicon_url="/static/favicon.svg")

    @app.get("/docs/oauth2-redirect", include_in_schema=False)
    async def docs_redirect() -> HTMLResponse:
        return get_swagger_ui_oauth2_redirect_html()


def _example_files() -> dict[str, Path]:
    """Name (file stem) -> path of every bundled demonstration, the special ones included."""
    if not EXAMPLES_DIR.is_dir():
        return {}
    files = sorted(EXAMPLES_DIR.glob("*.json")) + sorted(EXAMPLES_DIR.glob("special/*.json"))
    return {p.stem: p for p in files}


def examples() -> list[dict[str, Any]]:
    """The bundled demonstrations: ``name``, ``group`` (``demos`` or ``special``), ``size`` (bytes)."""
    return [{"name": name, "group": "special" if path.parent.name == "special" else "demos",
             "size": path.stat().st_size} for name, path in _example_files().items()]


def example_path(name: str) -> Path | None:
    """The file of the bundled demonstration ``name`` (one of :func:`examples`), else None: a
    client's name is only ever looked up, never made into a path."""
    return _example_files().get(name)
