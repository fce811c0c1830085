"""Entry point: `python -m services.intent` (a placeholder until the intent issue lands)."""
from shared.service import PlaceholderService, main_for


class IntentPlaceholder(PlaceholderService):
    name = "intent"


if __name__ == "__main__":
    main_for(IntentPlaceholder)
