"""Numbers the paper reports (D4RL scores, mean over 10 runs), to print beside ours."""

from __future__ import annotations

SIGMAS = (0.0, 0.05, 0.1, 0.2)

# Table "offline training evaluation": env -> method -> scores at SIGMAS.
OFFLINE: dict[str, dict[str, tuple[float, ...]]] = {
    "Hopper-v5": {
        "BC": (94.96, 61.51, 35.97, 10.45),
        "Stable BC": (94.63, 82.45, 61.45, 47.03),
        "CCIL": (94.53, 85.36, 73.07, 53.73),
        "RAIL": (94.48, 85.30, 77.06, 62.19),
    },
    "HalfCheetah-v5": {
        "BC": (92.43, 48.96, 24.91, 5.99),
        "Stable BC": (93.30, 74.05, 61.02, 19.48),
        "CCIL": (93.47, 84.13, 70.05, 42.39),
        "RAIL": (93.28, 89.27, 74.07, 49.57),
    },
    "Walker2d-v5": {
        "BC": (109.27, 65.77, 21.23, 1.30),
        "Stable BC": (108.40, 73.49, 51.84, 24.36),
        "CCIL": (108.78, 68.06, 54.84, 22.65),
        "RAIL": (108.77, 86.19, 69.57, 48.60),
    },
    "Ant-v5": {
        "BC": (92.86, 39.19, 21.81, 5.63),
        "Stable BC": (91.79, 52.45, 25.56, 18.77),
        "CCIL": (93.80, 59.28, 29.78, 21.81),
        "RAIL": (92.57, 68.20, 48.68, 38.68),
    },
}

# Table "regularisation effect" (σ = 0, 10k expert transitions): env -> (ISWBC, RAIL).
REGULARISER = {
    "Hopper-v5": (82.45, 88.03),
    "HalfCheetah-v5": (81.76, 84.92),
    "Walker2d-v5": (73.93, 78.36),
    "Ant-v5": (66.76, 71.37),
}

# Which of our methods the paper's columns correspond to.
OURS_TO_PAPER = {"bc-expert": "BC", "stable-bc": "Stable BC", "ccil": "CCIL", "rail": "RAIL"}

# Tables "supplementary demo type" (RAIL, D4RL score, mean (± as printed)): σ -> set -> env -> score.
COVERAGE = {
    0.05: {
        "ME": {"Hopper-v5": 79.52, "HalfCheetah-v5": 85.33, "Walker2d-v5": 78.74, "Ant-v5": 61.15},
        "ME+M": {"Hopper-v5": 82.99, "HalfCheetah-v5": 86.19, "Walker2d-v5": 81.52, "Ant-v5": 64.08},
        "ME+M+MR": {"Hopper-v5": 84.30, "HalfCheetah-v5": 88.97, "Walker2d-v5": 84.97, "Ant-v5": 66.17},
        "ME+M+MR+R": {"Hopper-v5": 85.30, "HalfCheetah-v5": 89.27, "Walker2d-v5": 86.19, "Ant-v5": 68.20},
    },
    0.2: {
        "ME": {"Hopper-v5": 12.62, "HalfCheetah-v5": 5.86, "Walker2d-v5": 11.32, "Ant-v5": 3.32},
        "ME+M": {"Hopper-v5": 44.86, "HalfCheetah-v5": 27.77, "Walker2d-v5": 34.98, "Ant-v5": 11.28},
        "ME+M+MR": {"Hopper-v5": 55.47, "HalfCheetah-v5": 33.62, "Walker2d-v5": 41.01, "Ant-v5": 22.22},
        "ME+M+MR+R": {"Hopper-v5": 62.19, "HalfCheetah-v5": 49.57, "Walker2d-v5": 48.60, "Ant-v5": 38.68},
    },
}

# Table "learning stability" (σ = 0.2, mean L1 between return and its EMA): method -> env -> value.
STABILITY = {
    "GAIL": {"Hopper-v5": 6.4, "HalfCheetah-v5": 9.2, "Walker2d-v5": 7.1, "Ant-v5": 10.1},
    "RAIL": {"Hopper-v5": 3.5, "HalfCheetah-v5": 5.4, "Walker2d-v5": 4.9, "Ant-v5": 14.8},
}
