"""Entry point: `python -m services.robot_sim [--config FILE] [--set sim.rate=2 ...]`."""
import services.robot_sim  # noqa: F401  (chooses MUJOCO_GL before mujoco is imported)
from services.robot_sim.service import RobotSimService
from shared.runtime.service import main_for

if __name__ == "__main__":
    main_for(RobotSimService)
