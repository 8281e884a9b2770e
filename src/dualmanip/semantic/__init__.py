"""The semantic path: instruction → stages → grounded regions → constraints → an end-effector pose.

``plan`` holds the stage format every planner returns (the paper's S_i = {a_i, O_i^a, O_i^p}) and its
validation against the scene's object catalogue; ``planner`` the Planner protocol and registry;
``embedded_planner`` the rule-based default that needs no model; ``vlm`` the OpenAI-compatible chat client
and the VLM planner (OpenAI, or a local vLLM / Ollama serving Qwen).
"""
