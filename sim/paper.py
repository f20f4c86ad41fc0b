"""The paper's reported results, for the comparison table (``emmae table``).

Isolation times are "p_i above 90 %" after the fault starts, removal times
"p_i back near zero" after it ends, in seconds, as read from Secs. VI-X.
Strings keep the paper's own qualifiers ("~2", "<5").
"""

PAPER_RESULTS = {
    "paper-vi": {
        "figure": "Fig. 6",
        "isolation": {"da1": "24", "da2": "10", "dr": "9", "de1": "8", "de2": "~8"},
        "removal": {"da1": "10", "da2": "30", "dr": "<5", "de1": "10", "de2": "22 (to no-fault)"},
    },
    "paper-vii": {
        "figure": "Fig. 8",
        "isolation": {"da1": "~2", "da2": "~2", "dr": "~2", "de1": "~5", "de2": "~5"},
        "removal": {s: "<2" for s in ("da1", "da2", "dr", "de1", "de2")},
    },
    "paper-viii": {
        "figure": "Fig. 14",
        "isolation": {"da1": "<5", "da2": "3", "dr": "1", "de1": "2", "de2": "3"},
        "removal": {s: "<1" for s in ("da1", "da2", "dr", "de1", "de2")},
    },
    "paper-ix": {
        "figure": "Fig. 16",
        "isolation_filtered": {s: "2.5 (average)" for s in ("da1", "da2", "dr", "de1", "de2")},
    },
    "paper-x": {
        "figure": "Fig. 18",
        "isolation": {"da1": "<=3.8 (first)", "de1": "<=2 (second)"},
    },
    "paper-viii-nofault-nosup": {"figure": "Fig. 13 top", "false_alarms": "ailerons at 110-115 s and 195-200 s"},
    "paper-viii-nofault": {"figure": "Fig. 13 bottom", "false_alarms": "none"},
}

TABLE_SCENARIOS = ("paper-vi", "paper-vii", "paper-viii", "paper-ix", "paper-x", "paper-viii-nofault-nosup",
                   "paper-viii-nofault")
