"""Reading, validating, writing and importing sessions (docs/session-format.md)."""

from sweepmap.io.importer import ImportError_, ImportNotice, import_tables
from sweepmap.io.inspect import InspectReport, inspect_session, render_inspect
from sweepmap.io.session import SessionError, read_session, validate_session, write_session

__all__ = [
    "ImportError_",
    "ImportNotice",
    "InspectReport",
    "SessionError",
    "import_tables",
    "inspect_session",
    "read_session",
    "render_inspect",
    "validate_session",
    "write_session",
]
