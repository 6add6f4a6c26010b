; The tabletop domain of tampil: one robot arm with a parallel-jaw gripper above a table.
;
; Predicates (the 13 the grounding model predicts; sim/predicates.py computes each from the
; simulator state with explicit tolerances and documents the geometric definition):
;   (free)           the gripper holds nothing
;   (holding ?x)     ?x is held in the gripper (for a handled fixture: its handle is grasped)
;   (ground ?x)      ?x rests directly on the table top
;   (clear ?x)       nothing rests on ?x and ?x is not held
;   (on ?x ?y)       ?x rests on ?y (contact, supported by it)
;   (above ?x ?y)    ?x is higher than ?y and overlaps it seen from above
;   (in ?x ?y)       ?x is inside the container ?y
;   (empty ?x)       the container ?x holds nothing (no particles, no objects)
;   (open ?x)        the articulation of ?x is in its active state: drawer pulled out, tap turned
;                    on, button pressed down, jar without its lid
;   (left ?x ?y) (right ?x ?y) (front ?x ?y) (behind ?x ?y)
;                    relative position on the table in the robot's frame; left(x,y) iff right(y,x)
;                    and front(x,y) iff behind(y,x)
;
; Effects model what each skill changes directly. Consequences that are not local to the
; action's arguments (an object two levels below becoming not-"above", spatial relations of a
; moved object) are left to re-grounding: after each action the observed state is authoritative.
(define (domain tabletop)
  (:requirements :strips :typing :negative-preconditions :equality)
  (:types
    movable fixture - object
    block cup lid bottle meat broom debris - movable
    pad marker grill rack dustpan jar bowl button handled - fixture
    tap drawer - handled)
  (:predicates
    (free)
    (holding ?x - object)
    (ground ?x - object)
    (clear ?x - object)
    (on ?x - object ?y - object)
    (above ?x - object ?y - object)
    (in ?x - object ?y - object)
    (empty ?x - object)
    (open ?x - object)
    (left ?x - object ?y - object)
    (right ?x - object ?y - object)
    (front ?x - object ?y - object)
    (behind ?x - object ?y - object))

  ; Pick a movable object up from the table.
  (:action pick
    :parameters (?o - movable)
    :precondition (and (free) (clear ?o) (ground ?o))
    :effect (and (holding ?o) (not (free)) (not (ground ?o)) (not (clear ?o))))

  ; Pick a movable object up from the object it rests on.
  (:action pick-from
    :parameters (?o - movable ?s - object)
    :precondition (and (free) (clear ?o) (on ?o ?s))
    :effect (and (holding ?o) (not (free)) (not (clear ?o)) (not (on ?o ?s))
                 (clear ?s)))

  ; Put the held object down on the table.
  (:action place
    :parameters (?o - movable)
    :precondition (holding ?o)
    :effect (and (ground ?o) (clear ?o) (free) (not (holding ?o))))

  ; Put the held object on top of another one.
  (:action put-on
    :parameters (?o - movable ?t - object)
    :precondition (and (holding ?o) (clear ?t) (not (= ?o ?t)))
    :effect (and (on ?o ?t) (above ?o ?t) (clear ?o) (free) (not (holding ?o)) (not (clear ?t))))

  ; Put the held object into a container (bowl, rack, dustpan, cup, drawer).
  (:action put-in
    :parameters (?o - movable ?c - fixture)
    :precondition (and (holding ?o))
    :effect (and (in ?o ?c) (clear ?o) (free) (not (holding ?o)) (not (empty ?c))))

  ; Close the gripper on the handle of a fixture (tap, drawer).
  (:action grasp
    :parameters (?h - handled)
    :precondition (and (free))
    :effect (and (holding ?h) (not (free)) (not (clear ?h))))

  ; Screw the held lid onto an open jar.
  (:action screw-in
    :parameters (?l - lid ?j - jar)
    :precondition (and (holding ?l) (open ?j) (clear ?j))
    :effect (and (on ?l ?j) (above ?l ?j) (clear ?l) (free) (not (holding ?l)) (not (open ?j))
                 (not (clear ?j))))

  ; Push an object lying on the table along the table onto a flat target pad.
  (:action slide-on
    :parameters (?o - movable ?t - pad)
    :precondition (and (free) (ground ?o) (clear ?o) (clear ?t))
    :effect (and (on ?o ?t) (above ?o ?t) (not (ground ?o)) (not (clear ?t))))

  ; Pull the grasped drawer open and let go of its handle.
  (:action open-drawer
    :parameters (?d - drawer)
    :precondition (and (holding ?d) (not (open ?d)))
    :effect (and (open ?d) (free) (clear ?d) (not (holding ?d))))

  ; Turn the grasped tap on and let go of it.
  (:action turn-on
    :parameters (?t - tap)
    :precondition (and (holding ?t) (not (open ?t)))
    :effect (and (open ?t) (free) (clear ?t) (not (holding ?t))))

  ; Sweep debris lying on the table into a dustpan with the held broom.
  (:action sweep
    :parameters (?b - broom ?d - debris ?p - dustpan)
    :precondition (and (holding ?b) (ground ?d))
    :effect (and (in ?d ?p) (not (ground ?d)) (not (empty ?p))))

  ; Pour the contents of the held, non-empty cup into another cup.
  (:action pour
    :parameters (?s - cup ?d - cup)
    :precondition (and (holding ?s) (not (empty ?s)) (not (= ?s ?d)))
    :effect (and (empty ?s) (not (empty ?d))))

  ; Press a button down with the closed gripper.
  (:action push
    :parameters (?b - button)
    :precondition (and (free) (not (open ?b)))
    :effect (and (open ?b)))

  ; Raise the held object above a target marker.
  (:action lift
    :parameters (?o - movable ?m - marker)
    :precondition (and (holding ?o))
    :effect (and (above ?o ?m))))
