"""The OpenAPI docs page at /docs, served offline from the Swagger UI files of the fastapi-swagger package."""

from __future__ import annotations

import base64
import hashlib
import re
from importlib import resources

from fastapi import FastAPI
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import Response
from fastapi.staticfiles import StaticFiles

from fastvg.interfaces.web.guard import content_security_policy

DOCS_ASSETS = "/docs-assets"


def add_offline_docs(app: FastAPI) -> None:
    """Serve the OpenAPI docs page at /docs from Swagger UI files installed with fastvg, not from a CDN:
    fastvg runs on machines without internet.

    The files come from the fastapi-swagger package (Swagger UI 5): FastAPI writes OpenAPI 3.1, which the
    Swagger UI 4 of the swagger-ui-bundle package refuses to render ("does not specify a valid version
    field"; tests/test_web_browser.py::test_api_docs_page_renders_offline). A mount, not a router: an
    APIRouter does not carry mounts into the app.
    """
    assets = str(resources.files("fastapi_swagger.resources"))
    app.mount(DOCS_ASSETS, StaticFiles(directory=assets), name="docs-assets")

    @app.get("/docs", include_in_schema=False)
    async def docs() -> Response:
        page = get_swagger_ui_html(
            openapi_url=app.openapi_url or "/openapi.json",
            title="fastvg API",
            swagger_js_url=f"{DOCS_ASSETS}/swagger-ui-bundle.js",
            swagger_css_url=f"{DOCS_ASSETS}/swagger-ui.css",
            swagger_favicon_url=f"{DOCS_ASSETS}/favicon-32x32.png",
        )
        page.headers["content-security-policy"] = content_security_policy(inline_script_hashes(bytes(page.body)))
        return page


def inline_script_hashes(html: bytes) -> tuple[str, ...]:
    """CSP sources (``sha256-...``) of a page's inline scripts: the one script that starts Swagger UI
    runs under a policy that allows no other inline script."""
    scripts = re.findall(rb"<script>(.*?)</script>", html, flags=re.DOTALL)
    return tuple("sha256-" + base64.b64encode(hashlib.sha256(s).digest()).decode() for s in scripts)
