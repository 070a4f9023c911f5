"""(placeholder package; implementation lands with its issue)"""
