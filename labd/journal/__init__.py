"""The queue journal: campaigns, queue items, trial results and history in SQLite (WAL,
`synchronous=FULL`) at `<state_dir>/labd.db`. See `labd.journal.store.Journal`."""

from labd.journal.aio import AsyncJournal
from labd.journal.records import (
    AddResult,
    CampaignRow,
    CampaignState,
    ClaimedItem,
    ConflictError,
    HistoryEntry,
    HistoryPage,
    InvalidInputError,
    ItemDetail,
    ItemRow,
    ItemState,
    JournalError,
    NotFoundError,
    RecoveredItem,
    ResultRow,
    TrialResult,
    TrialStatus,
)
from labd.journal.schema import DB_NAME, SCHEMA_VERSION
from labd.journal.store import MAX_ITEMS_PER_ADD, MAX_PAGE, Journal

__all__ = [
    "DB_NAME",
    "MAX_ITEMS_PER_ADD",
    "MAX_PAGE",
    "SCHEMA_VERSION",
    "AddResult",
    "AsyncJournal",
    "CampaignRow",
    "CampaignState",
    "ClaimedItem",
    "ConflictError",
    "HistoryEntry",
    "HistoryPage",
    "InvalidInputError",
    "ItemDetail",
    "ItemRow",
    "ItemState",
    "Journal",
    "JournalError",
    "NotFoundError",
    "RecoveredItem",
    "ResultRow",
    "TrialResult",
    "TrialStatus",
]
