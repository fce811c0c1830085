"""Entry point: `python -m services.perception [--config FILE] [--set perception.source=camera]`."""
from services.perception.service import PerceptionService
from shared.runtime.service import main_for

if __name__ == "__main__":
    main_for(PerceptionService)
