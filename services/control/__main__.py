"""Entry point: `python -m services.control` (a placeholder until the control issue lands)."""
from shared.service import PlaceholderService, main_for


class ControlPlaceholder(PlaceholderService):
    name = "control"


if __name__ == "__main__":
    main_for(ControlPlaceholder)
