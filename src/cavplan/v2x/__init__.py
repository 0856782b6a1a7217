"""V2X: the external environment model on the wire (paper Sec. II, IV-A).

Encoding of L_ext (:mod:`.codec`: a project-native MessagePack encoding by default, the ETSI
Collective Perception Message in UPER from a user-configured ASN.1 directory as the
standard option), signed envelopes (:mod:`.security`), and the transports (in-process and
Eclipse Zenoh). Times are on the planner's clock [s]; positions in the map frame [m].
"""
