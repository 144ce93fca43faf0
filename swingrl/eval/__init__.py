"""Evaluation harness: the paired episode sets, per-episode records and their metrics, parallel runs, reports.

``episodes`` says which episodes a level is judged on, ``metrics`` turns episode records into SR_s, SR_b, θ_s
and E (paper Sec. IV-C), ``evaluate`` runs methods × levels × episodes and stores records, ``report`` renders
them as summary.json, a Table II-style Markdown table and the swing-energy figure.
"""
