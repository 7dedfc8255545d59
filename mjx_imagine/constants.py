"""The paper's numbers, each defined once."""

RATE_LIMIT = 6.0  # motor rates lie in [-RATE_LIMIT, RATE_LIMIT] rad/s (paper: "0 to +-6")
N_MOTORS = 4  # front hip, front knee, rear hip, rear knee
MOVE_SECONDS = 1.0  # every real and imagined move lasts one second
FRAME_RATE = 50  # frames per second, as the paper records them

PIXELS_PER_METRE = 100.0  # the one pixel scale: the paper's "20 pixels" is 0.2 m
STUCK_PIXELS = 20.0  # a move shorter than this counts towards being stuck
STUCK_MOVES = 5  # this many short moves in a row trigger the recovery
RECOVERY_MOVES = 5  # one-second uniform random moves performed to get free

# An imagined robot is flagged as exploded when any generalised velocity exceeds this bound
# (m/s for the chassis slides, rad/s for hinges). Motors turn at most 6 rad/s and a tumbling chassis
# a few rad/s; 50 is far above anything physical for this robot and far below what a blown-up
# contact solve produces.
MAX_SPEED = 50.0
WORST_FITNESS = -1.0e6  # fitness of a flagged candidate: it can never be the fittest
# A winner's imagined dx at or below this is WORST_FITNESS, the guards' marker (every imagined robot
# of the cycle was flagged), not a prediction: fidelity summaries and plots leave it out.
FLAGGED_DX = 0.1 * WORST_FITNESS

# Fig. 2: the direction sectors of a move's displacement, in degrees from +x, counter-clockwise.
# The rightward sector is wider than the others, as in the paper.
RIGHT_HALF_ANGLE = 60.0  # right: [-60, 60]; up: (60, 140]; left: (140, 220]; down: (220, 300)
UP_LEFT_BOUNDARY = 140.0
