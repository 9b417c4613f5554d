"""Push-recovery contact planning with ANA*.

Will hold the contact-sequence search graph and the anytime ANA* planner guided by the learned
capturability model from :mod:`captrain`.
"""

__all__: list[str] = []
