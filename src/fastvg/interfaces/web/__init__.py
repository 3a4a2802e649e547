"""The browser interface: `fastvg serve` (server.py), the HTTP + WebSocket API and the page (static/).

Layout (the API's paths, fields and error JSON are the contract with static/app.js):

- app.py: ``create_app(agent, settings, camera)``, the factory only; ``ROUTERS`` lists the routers.
- guard.py: the ASGI guard in front of everything (Host, Origin, token, upload size).
- settings.py: ``WebSettings`` (token, limits), ``is_loopback``.
- service.py: ``WebService``, the one Agent with the lock that serialises its changes; takes
  image bytes, returns schema models, raises domain errors (fastvg.errors), never HTTP errors,
  and changes the memory only through the Agent's writing methods.
- deps.py: ``Service`` (a route parameter: the service from ``app.state``, overridable in tests
  with ``app.dependency_overrides[get_service]``) and ``read_upload``.
- schemas.py: pydantic request and response bodies (shown at /docs).
- handlers.py: every exception as ``{"error": kind, "message": text}``; a domain error carries its
  HTTP status and kind as the class attributes ``http_status`` and ``kind``.
- camera.py: ``ServerCamera``, a camera on the server's machine; archive.py: the memory as a zip.
- routes/: one module per resource (page, status, recognition, examples, labels, chat, camera,
  archive, live = the WebSocket, docs), each with ``router = APIRouter(...)``.

Adding a router: write ``routes/NAME.py`` with ``router = APIRouter(prefix="/api", tags=["NAME"])``
and routes that take ``service: Service`` (deps.py) and return a model of schemas.py; put the work
in a method of ``WebService`` that raises fastvg.errors classes; then add the line ``"NAME",`` to
``ROUTERS`` in app.py. That line is the only change outside the new module (and its tests).

Kept free of imports so that `fastvg --help` does not load the web stack.
"""

#: Largest image upload accepted (bytes), unless the server is started with another limit.
DEFAULT_MAX_IMAGE_BYTES = 16 * 1024 * 1024
#: Largest memory archive (zip) upload accepted (bytes).
DEFAULT_MAX_ARCHIVE_BYTES = 512 * 1024 * 1024
