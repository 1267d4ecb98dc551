"""Learning over a link: the learner on a host, the tracking controller and plant on a
target, as the paper's host PC and real-time target (docs/link.md).

`frame` is the wire format, `transport` the byte carriers (UDP, serial) behind one
interface, `endpoint` the stop-and-wait exchange (timeouts, resend, duplicates),
`target` the controller side (`icpwb bench serve`), `host` the learner side
(`icpwb run --link`)."""
