"""The browser interface: `fastvg serve` (server.py), the API (app.py) and the page (static/).

Kept free of imports so that `fastvg --help` does not load the web stack.
"""

#: Largest image upload accepted (bytes), unless the server is started with another limit.
DEFAULT_MAX_IMAGE_BYTES = 16 * 1024 * 1024
#: Largest memory archive (zip) upload accepted (bytes).
DEFAULT_MAX_ARCHIVE_BYTES = 512 * 1024 * 1024
