"""Entry point: `python -m services.planner` (a placeholder until the planner issue lands)."""
from shared.service import PlaceholderService, main_for


class PlannerPlaceholder(PlaceholderService):
    name = "planner"


if __name__ == "__main__":
    main_for(PlannerPlaceholder)
