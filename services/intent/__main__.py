"""Entry point: `python -m services.intent` (features in, placement heatmaps out)."""
from services.intent.service import IntentService
from shared.runtime.service import main_for

if __name__ == "__main__":
    main_for(IntentService)
