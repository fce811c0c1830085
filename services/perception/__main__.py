"""Entry point: `python -m services.perception` (a placeholder until the perception issue lands)."""
from shared.service import PlaceholderService, main_for


class PerceptionPlaceholder(PlaceholderService):
    name = "perception"


if __name__ == "__main__":
    main_for(PerceptionPlaceholder)
