"""Where the project's servers listen: this machine only (loopback) unless the user says otherwise.

The web viewer (``view --web``, ``--rerun web``) serves its page on :data:`DEFAULT_WEB_PORT` and its data
on the next port, bound to :data:`DEFAULT_WEB_HOST`. Light: no imports, so that ``dsa-mj --help`` stays
cheap.
"""

DEFAULT_WEB_PORT = 9090  #: a web viewer's page port (rerun's default; its data on the next port)
DEFAULT_WEB_HOST = "127.0.0.1"  #: a web viewer binds to this machine only unless told otherwise
