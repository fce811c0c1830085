"""Entry point: `python -m services.planner` (see services/planner/README.md)."""
from services.planner.service import PlannerService
from shared.runtime.service import main_for

if __name__ == "__main__":
    main_for(PlannerService)
