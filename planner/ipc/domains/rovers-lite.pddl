; Rovers-lite: a reduced Rovers (IPC 2002) with a constant and negative preconditions.
; Rovers drive over a waypoint graph, collect soil samples into a single-slot store (only when
; it is not full) and deliver them at the constant lander waypoint `base`; they calibrate their
; camera (only when it is not calibrated), image objectives, and transmit images from `base`.
; Taking an image uses up the calibration.
(define (domain rovers-lite)
  (:requirements :strips :typing :negative-preconditions)
  (:types rover waypoint sample objective)
  (:constants base - waypoint)
  (:predicates
    (at ?r - rover ?w - waypoint)
    (path ?from - waypoint ?to - waypoint)
    (sample-at ?s - sample ?w - waypoint)
    (carrying ?r - rover ?s - sample)
    (full ?r - rover)
    (delivered ?s - sample)
    (calibration-site ?w - waypoint)
    (calibrated ?r - rover)
    (visible ?o - objective ?w - waypoint)
    (have-image ?r - rover ?o - objective)
    (sent ?o - objective))

  (:action navigate
    :parameters (?r - rover ?from - waypoint ?to - waypoint)
    :precondition (and (at ?r ?from) (path ?from ?to))
    :effect (and (at ?r ?to) (not (at ?r ?from))))

  (:action collect
    :parameters (?r - rover ?s - sample ?w - waypoint)
    :precondition (and (at ?r ?w) (sample-at ?s ?w) (not (full ?r)))
    :effect (and (carrying ?r ?s) (full ?r) (not (sample-at ?s ?w))))

  (:action deliver
    :parameters (?r - rover ?s - sample)
    :precondition (and (at ?r base) (carrying ?r ?s))
    :effect (and (delivered ?s) (not (carrying ?r ?s)) (not (full ?r))))

  (:action calibrate
    :parameters (?r - rover ?w - waypoint)
    :precondition (and (at ?r ?w) (calibration-site ?w) (not (calibrated ?r)))
    :effect (calibrated ?r))

  (:action take-image
    :parameters (?r - rover ?o - objective ?w - waypoint)
    :precondition (and (at ?r ?w) (visible ?o ?w) (calibrated ?r))
    :effect (and (have-image ?r ?o) (not (calibrated ?r))))

  (:action transmit
    :parameters (?r - rover ?o - objective)
    :precondition (and (at ?r base) (have-image ?r ?o))
    :effect (sent ?o)))
