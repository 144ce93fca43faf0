"""Evaluation harness: per-episode records and their metrics, parallel resumable runs, reports and renderings.

``metrics`` turns episode records into SR_s, SR_b, θ_s and E (paper Sec. IV-C), ``evaluate`` runs methods ×
levels × episodes (the paired sets of ``swingrl.episodes``) and stores records, ``report`` renders them as
summary.json, a Table II-style Markdown table and the swing-energy figure, ``reproduce`` runs the paper's
experiments, ``render`` draws an episode of a method, ``wm_eval`` the world model's error by observation age.
"""
