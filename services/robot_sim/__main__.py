"""Entry point: `python -m services.robot_sim` (a placeholder until the robot_sim issue lands)."""
from shared.service import PlaceholderService, main_for


class RobotSimPlaceholder(PlaceholderService):
    name = "robot_sim"


if __name__ == "__main__":
    main_for(RobotSimPlaceholder)
