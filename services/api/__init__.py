"""The API service: the friction of every axle over REST, Server-Sent Events and a WebSocket.

Estimates and alarms arrive from the bus (or are handed to ``app.state.hub.ingest`` in
process); they are kept live in memory and written to the SQLite store, which survives
restarts. The API binds 127.0.0.1 unless told otherwise. OpenAPI at /docs.

Everything is read-only except acknowledging an alarm, which needs the bearer token of the
configuration (``--token-file`` or ``ADHESION_API_TOKEN``); without a configured token no
request may change anything.

  settings   ApiSettings          hub      live state, store writer, subscribers
  schemas    pydantic models      deps     the routes' dependencies
  routes/    one module per resource, listed in routes.ROUTERS
  app        create_app: the factory that wires them      main   `adhesion api`
"""

from services.api.app import create_app
from services.api.hub import Hub
from services.api.main import build_parser, main
from services.api.settings import ApiSettings

__all__ = ["ApiSettings", "Hub", "build_parser", "create_app", "main"]
