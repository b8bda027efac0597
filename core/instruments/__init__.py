"""The instruments a crew sets up: the transmitter model, the receiver array, and the
instrument files they are read from.
"""
