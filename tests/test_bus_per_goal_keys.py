"""A key per goal keeps nothing per goal (issue 31, section 4).

The controller manager publishes each goal's feedback and result on keys that name the goal
(``.../follow_joint_trajectory/feedback/<goal_id>``). Bus.publish declared a publisher per
key and kept it for the session's life: two per goal, never undeclared. The Zenoh router
(plem-launch) keeps about 3 KB per publisher it was told of, so plem-launch grew by
1.5-1.9 MB/min while a policy streamed 6 goals a second (the soak), and the controller
manager with it. A goal's keys are now put without a declared publisher."""

from conftest import wait_for


def test_goal_keys_declare_no_publisher_per_goal(router, request):
    from conftest import robot_name
    from plem_runtime.bus import keys
    from plem_runtime.bus import messages as m
    from plem_runtime.bus.session import Bus

    robot = robot_name(request)
    goals = [f"{i:012x}" for i in range(40)]
    got: dict[str, set[str]] = {"feedback": set(), "result": set()}
    with Bus.open(robot, connect=[router]) as listener, \
            Bus.open(robot, connect=[router]) as cm:
        listener.subscribe(keys.FJT_FEEDBACK, lambda f: got["feedback"].add(f.goal_id),
                           controller="arm_controller", goal_id="*")
        listener.subscribe(keys.FJT_RESULT, lambda r: got["result"].add(r.goal_id),
                           controller="arm_controller", goal_id="*")
        # a key that does not name a goal keeps its one publisher, as before
        cm.publish(keys.JOINT_STATES, m.JointState(stamp=0.0, name=["j"], position=[0.0],
                                                   velocity=[0.0], effort=[0.0]))

        def publish_all() -> bool:
            for goal in goals:
                fields = {"controller": "arm_controller", "goal_id": goal}
                cm.publish(keys.FJT_FEEDBACK, m.TrajectoryFeedback(
                    goal_id=goal, stamp=0.0, joint_names=["j"], desired=[0.0], actual=[0.0],
                    error=[0.0], time_from_start=0.0, duration=1.0), **fields)
                cm.publish(keys.FJT_RESULT, m.TrajectoryResult(
                    goal_id=goal, status=m.GoalStatus.SUCCEEDED), **fields)
            return got["feedback"] == set(goals) and got["result"] == set(goals)

        # delivered (published again until the subscribers' declarations have reached the
        # publisher's session: a put before that is dropped)
        wait_for(publish_all, timeout=30, interval=0.2,
                 what=lambda: f"every goal's feedback and result: {got}")
        # and no publisher kept per goal: 40 goals, 80 keys, only joint_states' publisher
        assert len(cm._publishers) == 1, sorted(cm._publishers)


def test_a_key_spec_is_hashed_by_its_template_and_told_apart_by_equality():
    """A spec keys the bus's maps of publishers on every publication: its hash is its
    template's (the generated one hashed every field, 0.5 us a lookup). Equal specs are one
    key; a pub and a query on one template are two."""
    import dataclasses

    from plem_runtime.bus import keys

    same = dataclasses.replace(keys.JOINT_STATES)
    assert same is not keys.JOINT_STATES and {keys.JOINT_STATES: 1}[same] == 1
    assert keys.TF_STATIC.template == keys.TF_STATIC_QUERY.template
    assert len({keys.TF_STATIC: 1, keys.TF_STATIC_QUERY: 2}) == 2
    assert len({spec for spec in vars(keys).values() if isinstance(spec, keys.KeySpec)}) == \
        len([spec for spec in vars(keys).values() if isinstance(spec, keys.KeySpec)])
