"""The recording contract and every table layout, in one place.

Nothing else in the project spells a topic name, a lake column or a warehouse column by hand:
import them from here (``schemas.topics``, ``schemas.lake``, ``schemas.warehouse``).
"""
