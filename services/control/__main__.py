"""Entry point: `python -m services.control` (HTTP API on control.host:control.port)."""
from services.control.service import ControlService
from shared.runtime.service import main_for

if __name__ == "__main__":
    main_for(ControlService)
