"""Operator calibration: does a level's data train a policy as well as its label says?"""
