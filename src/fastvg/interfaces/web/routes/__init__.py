"""The API's routers, one module per resource; each defines ``router = APIRouter(...)``.

The factory (app.py ``ROUTERS``) includes them by module name; see the package docstring for how
to add one.
"""
